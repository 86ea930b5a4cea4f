"""`parasight reconstruct --tracks` on the published dinosaur tracks (every camera posed, the COLMAP
text model read back by pycolmap, a reader we did not write, the TUM poses close to centres.txt) and
`parasight reconstruct SOURCE` on the synthetic camera, scored against its ground truth."""
import json
import re

import numpy as np
import pytest

from test_cli import run


def similarity_rms(a, b):
    """RMS distance after the least-squares similarity a -> b (Umeyama), in b's units."""
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A / len(a))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (A ** 2).sum(1).mean()
    return np.sqrt((((s * (R @ A.T)).T - B) ** 2).sum(1).mean())


def test_the_dinosaur_from_its_tracks(parasight, shared_data, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    out = tmp_path / "dino"
    result = run(parasight, "reconstruct", "--tracks", shared_data / "dinosaur" / "tracks.txt", "--out", out, "--threads", "2",
                 timeout=600)
    assert result.returncode == 0, result.stderr
    assert re.search(r"posed 36/36 frames", result.stdout)
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 36 and report["rms_reprojection_px"] < 1.0
    assert 1000 < report["intrinsics"]["fx"] < 10000, "a plausible focal length for this long-focus turntable"

    model = pycolmap.Reconstruction(str(out / "colmap"))
    assert model.num_cameras() == 1
    assert model.num_reg_images() == 36
    assert model.num_points3D() == report["points"]

    tum = np.array([[float(v) for v in line.split()] for line in (out / "poses.tum").read_text().splitlines()
                    if line and not line.startswith("#")])
    assert tum.shape == (36, 8) and (tum[:, 0] == np.arange(36)).all()
    centres = np.array([[float(v) for v in line.split()[1:]] for line in
                        (shared_data / "dinosaur" / "centres.txt").read_text().splitlines() if not line.startswith("#")])
    error = similarity_rms(tum[:, 1:4], centres)
    # 0.332 % with the two rounds of track joining across the loop, 0.706 % without (COLMAP: 0.358 %).
    assert report["tracks_merged"] > 100
    assert error < 0.0040, f"camera centres {100 * error:.2f} % of the radius off"


def test_the_dinosaur_from_its_images_with_our_tracker(parasight, shared_data, tmp_path):
    out = tmp_path / "dinoimg"
    result = run(parasight, "reconstruct", "replay:" + str(shared_data / "dinosaur"), "--keyframe-interval", "1",
                 "--window", "8", "--overlap", "4", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 36
    tum = np.array([[float(v) for v in line.split()] for line in (out / "poses.tum").read_text().splitlines()
                    if line and not line.startswith("#")])
    centres = np.array([[float(v) for v in line.split()[1:]] for line in
                        (shared_data / "dinosaur" / "centres.txt").read_text().splitlines() if not line.startswith("#")])
    error = similarity_rms(tum[:, 1:4], centres)
    # 0.415 % here with the re-observation that closes the turntable's loop, 0.63 % without, 1.40 %
    # before the tracker's drift correction (COLMAP: 0.358 %); before the strict re-find test 78 %.
    assert report["reobservations"] > 0
    assert error < 0.007, f"camera centres {100 * error:.2f} % of the radius off"


def test_reconstruct_refuses_malformed_tracks(parasight, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    result = run(parasight, "reconstruct", "--tracks", bad, "--out", tmp_path / "o")
    assert result.returncode == 2 and "odd number" in result.stderr
    # A binary file is named as such, and a stray byte is shown escaped, never echoed raw.
    bad.write_bytes(bytes(range(256)) * 4)
    result = run(parasight, "reconstruct", "--tracks", bad, "--out", tmp_path / "o")
    assert result.returncode == 2 and "holds binary data" in result.stderr, result.stderr
    bad.write_bytes(b"1 2 3 4\n5 \x01\x02zz 7 8\n")
    result = run(parasight, "reconstruct", "--tracks", bad, "--out", tmp_path / "o")
    assert result.returncode == 2 and "'\\x01\\x02zz' is not a number" in result.stderr, result.stderr
    assert all(ch == "\n" or 32 <= ord(ch) < 127 for ch in result.stderr)


def test_a_synthetic_source_through_the_pipeline_is_scored_against_its_ground_truth(parasight, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    out = tmp_path / "room"
    result = run(parasight, "reconstruct", "synthetic:room?frames=120&noise=0.5", "--out", out,
                 timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 120 and report["keyframes"] >= 40
    truth = report["ground_truth"]
    assert truth["trajectory_rms_percent"] < 0.5, truth
    assert truth["rotation_mean_deg"] < 1.0, truth
    assert report["live_pose"]["tracking"] >= 40
    assert report["live_pose"]["latency_p50_ms"] > 0
    model = pycolmap.Reconstruction(str(out / "colmap"))
    assert model.num_cameras() == 1
    assert model.num_reg_images() == report["frames_posed"]
    assert model.num_points3D() == report["points"]


def test_the_object_stays_accurate_where_its_corners_hide_tracked_points(parasight, tmp_path):
    # Circling the building, map points go behind its corners; predicted there, a loose re-find
    # latched onto the occluding wall and distorted the map (1.2 degrees, 3.4 px at 160 frames).
    out = tmp_path / "object"
    result = run(parasight, "reconstruct", "synthetic:object?frames=160&noise=0.5", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    truth = report["ground_truth"]
    assert report["frames_posed"] == 160
    assert truth["trajectory_rms_percent"] < 0.08, truth
    assert truth["rotation_mean_deg"] < 0.6, truth
    assert report["rms_reprojection_px"] < 1.5, report


def test_a_replay_with_a_lockstep_lag_gives_the_same_map_every_run(parasight, tmp_path):
    # The tracker runs ahead of the mapper, but each frame sees the map as it was a fixed number of
    # keyframes back, never whatever the mapper has finished by then. (A lag this long leaves the
    # tracker waiting seldom, so a frame that took the newest map would differ between runs.)
    poses = []
    for run_index in range(3):
        out = tmp_path / f"run{run_index}"
        result = run(parasight, "reconstruct", "synthetic:room?frames=80&noise=0.5", "--lockstep-lag", "20",
                     "--out", out, timeout=600)
        assert result.returncode == 0, result.stderr
        report = json.loads((out / "report.json").read_text())
        assert report["frames_posed"] == 80, report
        assert report["live_pose"]["tracking"] >= 30, report["live_pose"]
        poses.append((out / "poses.tum").read_text())
    assert poses[0] == poses[1] == poses[2]


def test_an_uncalibrated_long_lens_starts_near_its_focal_length(parasight, tmp_path):
    # A 20 degree lens is 2.7x the default guess (50 degrees) and nearly affine: a factorization fits
    # it about as well at any focal length, the refined first block does not.
    frames = tmp_path / "frames"
    result = run(parasight, "synth", "object", "--frames", "80", "--fov", "20", "--noise", "0.5", "--out", frames,
                 timeout=600)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    result = run(parasight, "reconstruct", f"replay:{frames}", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    true_focal = 640 / (2 * np.tan(np.radians(10)))
    assert report["frames_posed"] == 80, report
    assert abs(report["intrinsics"]["fx"] / true_focal - 1) < 0.1, (report["intrinsics"], report["focal_choice"])


def test_reconstruct_wants_a_source_or_tracks_not_both(parasight, tmp_path):
    neither = run(parasight, "reconstruct", "--out", tmp_path / "o")
    assert neither.returncode == 2 and "either a SOURCE or --tracks" in neither.stderr
    bad = run(parasight, "reconstruct", "nosuchscheme:x", "--out", tmp_path / "o")
    assert bad.returncode == 2, bad.stderr


def quaternion_matrix(qw, qx, qy, qz):
    w, x, y, z = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_errors_relative_to_first(colmap_images, truth_rotations):
    """Degrees between the estimated and true rotation of each posed frame relative to the first
    posed frame. colmap_images: images.txt text; truth_rotations: {frame: world_from_cam 3x3}."""
    lines = [line for line in colmap_images.splitlines() if not line.startswith("#")]
    estimated = {}
    for line in lines[0::2]:
        v = line.split()
        if len(v) < 10:
            continue
        estimated[int(v[9].split("_")[1])] = quaternion_matrix(*(float(x) for x in v[1:5])).T
    frames = sorted(set(estimated) & set(truth_rotations))
    first = frames[0]
    errors = []
    for f in frames:
        relative_est = estimated[first].T @ estimated[f]
        relative_gt = truth_rotations[first].T @ truth_rotations[f]
        errors.append(np.degrees(np.arccos(np.clip((np.trace(relative_gt.T @ relative_est) - 1) / 2, -1, 1))))
    return len(estimated), np.array(errors)


def tum_rotation_errors(tum, out):
    truth = {}
    rows = [line.split() for line in (tum / "groundtruth_frames.tum").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    for i, row in enumerate(rows):
        qx, qy, qz, qw = (float(v) for v in row[4:8])
        truth[i] = quaternion_matrix(qw, qx, qy, qz)
    return rotation_errors_relative_to_first((out / "colmap" / "images.txt").read_text(), truth)


def test_real_hand_held_footage_with_its_published_calibration_is_posed_throughout(parasight, shared_data, tmp_path):
    """TUM fr1_rpy (a Kinect turned fast about all three axes, blur, rolling shutter, a distorted
    lens with k1 k2 p1 p2 k3): every frame posed on default settings, rotations against the motion
    capture. (The issue's goal is a mean under 1 degree; this test holds today's level.)"""
    tum = shared_data / "tum_fr1_rpy"
    out = tmp_path / "tum"
    result = run(parasight, "reconstruct", "replay:" + str(tum / "rgb"), "--calib", tum / "intrinsics.yaml", "--out", out,
                 timeout=600)
    assert result.returncode == 0, result.stderr
    assert "keyframes of" in result.stderr and "by image motion" in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["intrinsics"]["fx"] == pytest.approx(517.3), "a calibration is held fixed by default"
    posed, errors = tum_rotation_errors(tum, out)
    assert posed >= 285, f"{posed}/300 frames posed"
    # The camera swings 90 degrees away and back: the loops found by appearance are closed (without
    # that the map keeps the swing's drift: 4.6 mean, 8.0 max). The default run measures 3.2 mean,
    # 5.5 max; the result moves by half a degree with small changes anywhere in the pipeline.
    assert report["loops"]["corrections"] > 0 and report["loops"]["tracks_joined"] > 0, report["loops"]
    assert errors.mean() < 4.0 and errors.max() < 8.0, f"rotation error mean {errors.mean():.2f}, max {errors.max():.2f} deg"


def test_refining_a_published_calibration_keeps_it_a_camera(parasight, shared_data, tmp_path):
    """--refine-intrinsics on TUM fr1_rpy: a released five-coefficient Brown lens can fold or send
    the focal length to zero (every point far off-axis, the polynomial projecting); such a release
    is refused with a warning and the map stays that of a camera near its calibration."""
    tum = shared_data / "tum_fr1_rpy"
    out = tmp_path / "tum"
    result = run(parasight, "reconstruct", "replay:" + str(tum / "rgb"), "--calib", tum / "intrinsics.yaml",
                 "--refine-intrinsics", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["intrinsics"]["fx"] == pytest.approx(517.3, rel=0.05), report["intrinsics"]
    posed, errors = tum_rotation_errors(tum, out)
    assert posed >= 285, f"{posed}/300 frames posed"
    assert errors.mean() < 7.0, f"rotation error mean {errors.mean():.2f} deg"


def test_real_hand_held_footage_without_a_calibration_finds_its_focal_length_and_is_posed_throughout(
        parasight, shared_data, tmp_path):
    """TUM fr1_rpy without --calib (what a webcam user runs): the first window's tracks are
    explained by a rotation only at one focal length (the published calibration says 517 px), the
    map starts from it and every frame is posed."""
    tum = shared_data / "tum_fr1_rpy"
    out = tmp_path / "tum"
    result = run(parasight, "reconstruct", "replay:" + str(tum / "rgb"), "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["focal_choice"].startswith("focal length from the rotation"), report["focal_choice"]
    assert report["intrinsics"]["fx"] == pytest.approx(517.3, rel=0.06), report["intrinsics"]
    posed, errors = tum_rotation_errors(tum, out)
    assert posed >= 285, f"{posed}/300 frames posed"
    # Measured 2.1 mean (3.3 without the loop closure).
    assert errors.mean() < 3.0, f"rotation error mean {errors.mean():.2f} deg"


def test_the_dinosaur_from_its_images_on_default_settings(parasight, shared_data, tmp_path):
    out = tmp_path / "dinodefault"
    result = run(parasight, "reconstruct", "replay:" + str(shared_data / "dinosaur"), "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 36 and report["keyframes"] == 36, "10 degrees a frame: every frame a keyframe"
    tum = np.array([[float(v) for v in line.split()] for line in (out / "poses.tum").read_text().splitlines()
                    if line and not line.startswith("#")])
    centres = np.array([[float(v) for v in line.split()[1:]] for line in
                        (shared_data / "dinosaur" / "centres.txt").read_text().splitlines() if not line.startswith("#")])
    error = similarity_rms(tum[:, 1:4], centres)
    assert error < 0.006, f"camera centres {100 * error:.2f} % of the radius off"


@pytest.mark.parametrize("lens", ["k1=-0.25&k2=0.08&k3=0.02&p1=0.002&p2=-0.001",
                                  "lens=fisheye&k1=0.05&k2=-0.01&fov=90"])
def test_strong_brown_and_fisheye_lenses_are_posed_throughout(parasight, tmp_path, lens):
    out = tmp_path / "lens"
    result = run(parasight, "reconstruct", f"synthetic:object?frames=150&noise=0.5&{lens}", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 150
    assert report["ground_truth"]["trajectory_rms_percent"] < 0.05
    assert report["ground_truth"]["rotation_mean_deg"] < 0.2


@pytest.mark.parametrize("event, unposed", [
    ("blackout=100:10", 10),   # a covered lens: its black frames cannot be posed, every other frame is
    ("whip=100:12:90", 8),     # 90 degrees away and back in 12 frames: every track is lost
    ("hold=80:60", 0),         # two seconds of turning in place
    ("exposure=60:30:0.4", 0),  # auto exposure darkening the image to 40 %
])
def test_what_breaks_real_footage_leaves_the_rest_of_the_sequence_posed_in_one_map(parasight, tmp_path, event, unposed):
    out = tmp_path / "events"
    result = run(parasight, "reconstruct", f"synthetic:object?frames=200&noise=0.5&{event}", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] >= 200 - unposed, report["frames_posed"]
    # One similarity takes every posed camera onto the truth: one map, not pieces.
    truth = report["ground_truth"]
    assert truth["trajectory_rms_percent"] < 0.05, truth
    assert truth["rotation_mean_deg"] < 0.2, truth
    if event.startswith(("blackout", "whip")):
        # After the gap the tracker starts over with new tracks; they were linked to the map's.
        assert "relinked" in result.stderr
        times = [float(line.split()[0]) for line in (out / "poses.tum").read_text().splitlines() if line and line[0] != "#"]
        assert max(times) == pytest.approx(199 / 30, abs=1e-3), "the frames after the gap are posed"


def test_a_blackout_no_appearance_link_bridges_leaves_two_segments_each_right_and_every_other_frame_posed(parasight, tmp_path):
    """Three seconds of covered lens in the room: the camera has turned on by then and the first
    keyframes after it match none of the map's newest by appearance, so no relink bridges the gap. The
    session goes on in a second map segment; both are right in their own worlds, and the files say so."""
    out = tmp_path / "segments"
    result = run(parasight, "reconstruct", "synthetic:room?frames=300&noise=0.5&blackout=100:90", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "started map segment 1" in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["frames_posed"] == 210, report["frames_posed"]  # every frame but the 90 black ones
    segments = report["segments"]
    assert segments["count"] == 2, segments
    assert [s["frames_posed"] for s in segments["segments"]] == [100, 110]
    assert segments["events"] and segments["events"][0]["event"] == "started map segment 1"
    for scored in report["ground_truth"]["segments"]:
        assert scored["trajectory_rms_percent"] < 0.05, scored
        assert scored["rotation_mean_deg"] < 0.2, scored
    # The largest segment at the top, each in its own folder.
    lines = lambda path: [line for line in path.read_text().splitlines() if line and line[0] != "#"]
    assert len(lines(out / "poses.tum")) == 110
    assert len(lines(out / "segment-0" / "poses.tum")) == 100
    assert len(lines(out / "segment-1" / "poses.tum")) == 110
    assert (out / "segment-1" / "colmap" / "images.txt").exists()


def test_a_calibration_for_another_image_size_is_refused_naming_both(parasight, tmp_path):
    """A 1280x720 calibration on a 640x480 camera would be another camera's focal length and
    principal point: refused (exit 2) before any frame is read, both sizes in the message."""
    calib = tmp_path / "hd.yaml"
    calib.write_text("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\n"
                     "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                     "   data: [ 900., 0., 640., 0., 900., 360., 0., 0., 1. ]\n")
    result = run(parasight, "reconstruct", "synthetic:object?frames=20", "--calib", calib, "--out", tmp_path / "out")
    assert result.returncode == 2, result.stderr
    assert "1280x720" in result.stderr and "640x480" in result.stderr, result.stderr


def test_calib_scale_scales_a_calibration_of_the_same_aspect_ratio_and_still_refuses_another(parasight, tmp_path):
    """--calib-scale: a 1280x960 calibration of the synthetic 640x480 camera (the same sensor read out
    at twice the size) is scaled to the source's pixels; a 16:9 one is another crop and still refused."""
    double = tmp_path / "double.yaml"
    double.write_text("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 960\n"
                      "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                      "   data: [ 1065.138, 0., 639.5, 0., 1065.138, 479.5, 0., 0., 1. ]\n")
    out = tmp_path / "scaled"
    result = run(parasight, "reconstruct", "synthetic:object?frames=40", "--calib", double, "--calib-scale", "--out", out,
                 timeout=300)
    assert result.returncode == 0, result.stderr
    k = json.loads((out / "report.json").read_text())["intrinsics"]
    assert (k["width"], k["height"]) == (640, 480)
    assert k["fx"] == pytest.approx(532.569) and k["cx"] == pytest.approx(319.5) and k["cy"] == pytest.approx(239.5), k
    without = run(parasight, "reconstruct", "synthetic:object?frames=40", "--calib", double, "--out", tmp_path / "refused")
    assert without.returncode == 2 and "--calib-scale" in without.stderr, without.stderr
    wide = tmp_path / "wide.yaml"
    wide.write_text("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\n"
                    "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                    "   data: [ 900., 0., 640., 0., 900., 360., 0., 0., 1. ]\n")
    refused = run(parasight, "reconstruct", "synthetic:object?frames=40", "--calib", wide, "--calib-scale", "--out", tmp_path / "wide")
    assert refused.returncode == 2 and "aspect ratio" in refused.stderr, refused.stderr
