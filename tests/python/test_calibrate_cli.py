"""`parasight calibrate` on the synthetic board with a known lens, its YAML used through --calib
to reconstruct another scene seen through the same lens, and `reconstruct --scale-from` in metres."""
import json
import re

import pytest

from test_cli import run

LENS = "k1=-0.25&k2=0.08&k3=-0.01&p1=0.001&p2=-0.0005"
TRUE_FOCAL = 320 / 0.6008606190275604  # 640 px over a 62 degree field of view: 0.5 width / tan(31 deg)


def yaml_numbers(text, key):
    block = re.search(key + r":.*?data: \[(.*?)\]", text, re.S)
    assert block, f"no {key} in the calibration"
    return [float(v) for v in block.group(1).replace("\n", " ").split(",")]


def test_a_board_calibration_recovers_the_lens_and_poses_another_scene_through_it(parasight, tmp_path):
    calib = tmp_path / "calib.yaml"
    result = run(parasight, "calibrate", f"synthetic:board?frames=450&noise=0.5&{LENS}", "--out", calib, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "views kept" in result.stderr and "RMS" in result.stdout
    text = calib.read_text()
    camera = yaml_numbers(text, "camera_matrix")
    fx, cx, fy, cy = camera[0], camera[2], camera[4], camera[5]
    assert abs(fx / TRUE_FOCAL - 1) < 0.005 and abs(fy / TRUE_FOCAL - 1) < 0.005, (fx, fy)
    assert abs(cx - 319.5) < 0.005 * 319.5 and abs(cy - 239.5) < 0.005 * 239.5, (cx, cy)
    k1, k2, p1, p2, k3 = yaml_numbers(text, "distortion_coefficients")
    assert abs(k1 + 0.25) < 0.01 and abs(k2 - 0.08) < 0.02, (k1, k2)
    assert "distortion_model: plumb_bob" in text and "standard_deviations:" in text

    # The same lens on the object scene, calibrated only by the file just written.
    out = tmp_path / "object"
    result = run(parasight, "reconstruct", f"synthetic:object?frames=90&noise=0.5&{LENS}", "--calib", calib,
                 "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["intrinsics"]["calibrated"] is True
    assert report["frames_posed"] == 90
    assert report["ground_truth"]["rotation_mean_deg"] < 0.2
    assert report["ground_truth"]["trajectory_rms_percent"] < 0.05


def test_a_charuco_board_calibration_recovers_the_lens(parasight, tmp_path):
    calib = tmp_path / "charuco.yaml"
    result = run(parasight, "calibrate", f"synthetic:charuco?frames=450&noise=0.5&{LENS}", "--board",
                 "charuco:10x7:25:18:4x4_50", "--out", calib, timeout=300)
    if "aruco module" in result.stderr:
        pytest.skip("this build has no OpenCV aruco module")
    assert result.returncode == 0, result.stderr
    text = calib.read_text()
    assert 'board: "charuco:10x7:25:18:4x4_50"' in text
    camera = yaml_numbers(text, "camera_matrix")
    fx, cx, fy, cy = camera[0], camera[2], camera[4], camera[5]
    assert abs(fx / TRUE_FOCAL - 1) < 0.005 and abs(fy / TRUE_FOCAL - 1) < 0.005, (fx, fy)
    assert abs(cx - 319.5) < 0.005 * 319.5 and abs(cy - 239.5) < 0.005 * 239.5, (cx, cy)


def test_calibrate_refuses_a_square_board_and_says_when_it_saw_too_few_views(parasight, tmp_path):
    result = run(parasight, "calibrate", "synthetic:board?frames=5", "--board", "chessboard:9x9:25",
                 "--out", tmp_path / "c.yaml")
    assert result.returncode == 2
    assert "square board is ambiguous" in result.stderr
    result = run(parasight, "calibrate", "synthetic:object?frames=20", "--out", tmp_path / "c.yaml", timeout=120)
    assert result.returncode == 1
    assert "views of the board were kept" in result.stderr
    assert not (tmp_path / "c.yaml").exists()


def test_a_board_in_the_sequence_puts_the_map_in_metres(parasight, tmp_path):
    out = tmp_path / "board"
    result = run(parasight, "reconstruct", "synthetic:board?frames=150&noise=0.5", "--scale-from",
                 "board:chessboard:9x6:25", "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["unit"] == "metres"
    assert report["scale"]["frames"] >= 3 and report["scale"]["corners"] == 54
    # The synthetic world is in metres: the map, scaled, needs no scale to match it.
    assert abs(report["ground_truth"]["map_to_truth_scale"] - 1) < 0.01, report["ground_truth"]


def test_an_aruco_marker_in_the_sequence_puts_the_map_in_metres(parasight, tmp_path):
    out = tmp_path / "marker"
    result = run(parasight, "reconstruct", "synthetic:marker?frames=150&noise=0.5", "--scale-from",
                 "marker:4x4_50:7:100", "--out", out, timeout=600)
    if "needs ArUco support" in result.stderr:
        pytest.skip("this build has no OpenCV aruco module")
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["unit"] == "metres"
    assert report["scale"]["from"].startswith("marker:4x4_50:7:100mm in ")
    assert report["scale"]["frames"] >= 3 and report["scale"]["corners"] == 4
    assert abs(report["ground_truth"]["map_to_truth_scale"] - 1) < 0.01, report["ground_truth"]
    # Another id is not in the scene: the scale cannot be fixed, and the run says so.
    out = tmp_path / "other"
    result = run(parasight, "reconstruct", "synthetic:marker?frames=60&noise=0.5", "--scale-from",
                 "marker:4x4_50:8:100", "--out", out, timeout=600)
    assert result.returncode == 1
    assert "found in 0 posed frames" in json.loads((out / "report.json").read_text())["scale"]["error"]
    result = run(parasight, "reconstruct", "synthetic:marker?frames=5", "--scale-from", "marker:9x9:1:100",
                 "--out", tmp_path / "bad")
    assert result.returncode == 2 and "unknown dictionary" in result.stderr


def test_a_known_camera_height_above_the_ground_puts_the_map_in_metres(parasight, tmp_path):
    # The synthetic board scene's camera over the desk: its median height is what a user would give.
    truth = tmp_path / "truth"
    assert run(parasight, "synth", "board", "--frames", "150", "--out", truth, timeout=300).returncode == 0
    heights = sorted(float(line.split()[3]) for line in (truth / "groundtruth.tum").read_text().splitlines()
                     if line and not line.startswith("#"))
    height = heights[len(heights) // 2]
    out = tmp_path / "height"
    result = run(parasight, "reconstruct", "synthetic:board?frames=150&noise=0.5", "--scale-from", f"height:{height}m",
                 "--out", out, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["unit"] == "metres" and report["scale"]["from"].startswith("camera height")
    assert abs(report["ground_truth"]["map_to_truth_scale"] - 1) < 0.01, report["ground_truth"]
    # A scene with no ground in its map says so and keeps its own units.
    out = tmp_path / "object"
    result = run(parasight, "reconstruct", "synthetic:object?frames=60&noise=0.5", "--scale-from", "height:5m",
                 "--out", out, timeout=600)
    assert result.returncode == 1
    assert "the ground must be in view" in json.loads((out / "report.json").read_text())["scale"]["error"]
    assert run(parasight, "reconstruct", "synthetic:object?frames=5", "--scale-from", "height:tall",
               "--out", tmp_path / "bad").returncode == 2


def test_a_metric_scale_that_cannot_be_fixed_is_said_and_the_map_is_kept_in_its_own_units(parasight, tmp_path):
    result = run(parasight, "reconstruct", "v4l2:/dev/video0", "--scale-from", "board:chessboard:9x6:25",
                 "--out", tmp_path / "cam")
    assert result.returncode == 2 and "record it first" in result.stderr
    out = tmp_path / "object"
    result = run(parasight, "reconstruct", "synthetic:object?frames=60", "--scale-from", "board:chessboard:9x6:25",
                 "--out", out, timeout=600)
    assert result.returncode == 1
    assert "no metric scale" in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["unit"] == "map units" and "found in 0 posed frames" in report["scale"]["error"]
    assert (out / "poses.tum").exists() and (out / "points.ply").exists()
