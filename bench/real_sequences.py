#!/usr/bin/env python3
"""parasight on the real sequences of ../shared/data with default settings, and COLMAP beside it.

For each sequence this runs `parasight reconstruct replay:DIR --out OUT` (with the published
calibration where a row says so, and no other flag) and scores the poses it writes against the
sequence's ground truth:

  - frames posed (of the frames in the sequence);
  - rotation error relative to the first posed frame, degrees (mean / median / max): the angle of
    R_gt(0->i)^T R_est(0->i), which needs no alignment and is what a rotation-dominant hand-held
    sequence such as TUM fr1_rpy is judged by;
  - camera centres after the least-squares similarity to the ground truth (Umeyama): RMS in the
    ground truth's units (metres for TUM), and for the dinosaur in % of the turntable's radius;
  - wall time and frames per second.

When pycolmap is importable (it is in the test venv: scripts/dev venv), COLMAP runs on the same frames
in the same run (SIFT, sequential matching with overlap 10, incremental mapping; its largest model
is scored), and its row is printed beside ours. --no-colmap skips it (COLMAP takes minutes).

  .venv/bin/python bench/real_sequences.py                        # every sequence, with COLMAP
  .venv/bin/python bench/real_sequences.py --sequences tum-calib --no-colmap
  .venv/bin/python bench/real_sequences.py --markdown docs/real-sequences-results.md

It also runs TUM with its calibration again with each of a few settings moved a little off its
default (--no-sensitivity skips that), and plays TUM live (30 fps, --free-running), on a quiet
machine and with a busy loop holding one core, and prints the live pose's figures (--no-live skips
that).

Exit code 77 (skipped) when ../shared/data is absent.
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# ---- geometry -------------------------------------------------------------------------------------

def quat_to_matrix(qw, qx, qy, qz):
    q = np.array([qw, qx, qy, qz], dtype=float)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_angle_deg(r):
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2))))


def similarity_rms(a, b):
    """RMS distance after the least-squares similarity a -> b (Umeyama), in b's units."""
    if len(a) < 3:
        return float("nan")
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A / len(a))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    denom = (A ** 2).sum(1).mean()
    s = np.trace(np.diag(S) @ D) / denom if denom > 0 else 1.0
    return float(np.sqrt((((s * (R @ A.T)).T - B) ** 2).sum(1).mean()))


def score(estimated, truth):
    """estimated, truth: {frame index: (world_from_cam R, camera centre)}. Rotation errors relative to
    the first frame both have, centre RMS after a similarity."""
    common = sorted(set(estimated) & set(truth))
    if not common:
        return {"rotation_mean_deg": float("nan"), "rotation_median_deg": float("nan"),
                "rotation_max_deg": float("nan"), "centre_rms": float("nan")}
    f0 = common[0]
    re0, rt0 = estimated[f0][0], truth[f0][0]
    errors = []
    for f in common:
        if rt0 is None:
            break
        rel_est = re0.T @ estimated[f][0]
        rel_gt = rt0.T @ truth[f][0]
        errors.append(rotation_angle_deg(rel_gt.T @ rel_est))
    errors = np.array(errors if errors else [float("nan")])
    centres_est = np.array([estimated[f][1] for f in common])
    centres_gt = np.array([truth[f][1] for f in common])
    return {"rotation_mean_deg": float(errors.mean()), "rotation_median_deg": float(np.median(errors)),
            "rotation_max_deg": float(errors.max()), "centre_rms": similarity_rms(centres_est, centres_gt)}


def aligned_rotation_mean_deg(estimated, truth):
    """Mean rotation error after the one rotation between the two worlds that fits every frame best
    (chordal L2): the shape of the rotation path, without the first frame's own error."""
    common = sorted(set(estimated) & set(truth))
    if not common or truth[common[0]][0] is None:
        return float("nan")
    m = sum(truth[f][0] @ estimated[f][0].T for f in common)
    u, _, vt = np.linalg.svd(m)
    world = u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.mean([rotation_angle_deg(truth[f][0].T @ world @ estimated[f][0]) for f in common]))


# ---- ground truth -------------------------------------------------------------------------------------

def tum_truth(folder):
    """groundtruth_frames.tum: one camera-to-world pose per frame, in frame order."""
    truth = {}
    rows = [line.split() for line in (folder / "groundtruth_frames.tum").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    for i, row in enumerate(rows):
        t = np.array([float(v) for v in row[1:4]])
        qx, qy, qz, qw = (float(v) for v in row[4:8])
        truth[i] = (quat_to_matrix(qw, qx, qy, qz), t)
    return truth


def dinosaur_truth(folder):
    """centres.txt (radius 1). The 3x4 cameras of cameras.txt are not metric (their K has a skew, fx/fy
    of 1.4 and a principal point 800 px off the image), so their rotations are not scored."""
    truth = {}
    for line in (folder / "centres.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        v = line.split()
        truth[int(v[0])] = (None, np.array([float(x) for x in v[1:4]]))
    return truth


# ---- our poses and COLMAP's ---------------------------------------------------------------------------

def read_colmap_images(path, name_to_frame):
    """images.txt -> {frame: (world_from_cam R, centre)}."""
    poses = {}
    # Two lines per image (the second, its 2-D points, may be empty).
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    for line in lines[0::2]:
        if not line.strip():
            continue
        v = line.split()
        qw, qx, qy, qz, tx, ty, tz = (float(x) for x in v[1:8])
        frame = name_to_frame(v[9])
        if frame is None:
            continue
        r_cw = quat_to_matrix(qw, qx, qy, qz)
        centre = -r_cw.T @ np.array([tx, ty, tz])
        poses[frame] = (r_cw.T, centre)
    return poses


def run_parasight(parasight, folder, calib, out, extra=()):
    command = [str(parasight), "reconstruct", "replay:" + str(folder), "--out", str(out), *extra]
    if calib:
        command += ["--calib", str(calib)]
    start = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True)
    seconds = time.monotonic() - start
    poses = {}
    if result.returncode == 0:
        # frame_%06d, numbered from the first frame of the replay
        poses = read_colmap_images(out / "colmap" / "images.txt",
                                   lambda name: int(name.split("_")[1]) if name.startswith("frame_") else None)
    report = {}
    if (out / "report.json").exists():
        report = json.loads((out / "report.json").read_text())
    return poses, seconds, result, report


def run_colmap(images, out):
    import pycolmap  # optional: the caller checks it imports
    if hasattr(pycolmap, "logging") and hasattr(pycolmap.logging, "minloglevel"):
        pycolmap.logging.minloglevel = 2
    database = out / "database.db"
    image_dir = out / "images"
    image_dir.mkdir(parents=True, exist_ok=True)
    for i, src in enumerate(images):
        os.symlink(src, image_dir / f"{i:06d}{src.suffix}")
    start = time.monotonic()
    pycolmap.extract_features(database, image_dir, camera_mode=pycolmap.CameraMode.SINGLE)
    if hasattr(pycolmap, "SequentialPairingOptions"):  # pycolmap >= 3.12
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = 10
        pycolmap.match_sequential(database, pairing_options=pairing)
    else:
        options = pycolmap.SequentialMatchingOptions()
        options.overlap = 10
        pycolmap.match_sequential(database, matching_options=options)
    models = pycolmap.incremental_mapping(database, image_dir, out / "sparse")
    seconds = time.monotonic() - start
    if not models:
        return {}, seconds, 0
    best = max(models.values(), key=lambda m: m.num_reg_images())
    poses = {}
    for image in best.images.values():
        frame = int(Path(image.name).stem)
        pose = image.cam_from_world() if callable(getattr(image, "cam_from_world", None)) else image.cam_from_world
        r_cw = pose.rotation.matrix()
        centre = -r_cw.T @ pose.translation
        poses[frame] = (r_cw.T, centre)
    return poses, seconds, len(models)


def run_live(parasight, folder, calib, out, busy):
    """TUM played at its 30 fps with --free-running (what a webcam user sees); `busy`: a busy loop
    holds one of the cores meanwhile. Returns the report's live-pose figures and the frames the
    pipeline received."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        command = [str(parasight), "reconstruct", "replay:" + str(folder) + "?rate=realtime", "--free-running",
                   "--out", str(out), "--calib", str(calib)]
        result = subprocess.run(command, capture_output=True, text=True)
        out.mkdir(parents=True, exist_ok=True)
        (out / "stderr.log").write_text(result.stderr)  # kept with --keep, for a look at a bad run
    finally:
        if spinner:
            spinner.kill()
            spinner.wait()
    if result.returncode != 0 or not (out / "report.json").exists():
        return None
    report = json.loads((out / "report.json").read_text())
    return report["live_pose"], report["frames"], live_rotation_errors(out / "live.csv", tum_truth(folder.parent))


def live_rotation_errors(csv_path, truth, fps=30.0):
    """The live poses of live.csv (POSE_TRACKING and POSE_ROTATION_ONLY, in the first posed frame's map
    segment) scored against the ground truth: rotation errors relative to that first frame, degrees.
    A folder replay's device time is index / fps."""
    estimated, first_segment = {}, None
    for row in csv_path.read_text().splitlines()[1:]:
        v = row.split(",")
        if v[2] not in ("POSE_TRACKING", "POSE_ROTATION_ONLY") or not v[6]:
            continue
        if first_segment is None:
            first_segment = v[5]
        if v[5] != first_segment:
            continue
        qx, qy, qz, qw = (float(x) for x in v[9:13])
        estimated[round(float(v[1]) * fps)] = (quat_to_matrix(qw, qx, qy, qz), np.array([float(x) for x in v[6:9]]))
    s = score(estimated, truth)
    return s["rotation_mean_deg"], s["rotation_max_deg"]


def colmap_available(who):
    """Whether pycolmap imports (it is optional); quiets COLMAP's per-image logging when it does."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    try:
        import pycolmap  # noqa: F401
        return True
    except ImportError:
        print(f"{who}: pycolmap is not importable: COLMAP rows skipped", file=sys.stderr)
        return False


def pycolmap_version():
    try:
        import pycolmap
        return pycolmap.__version__
    except ImportError:
        return "(not installed: no COLMAP rows)"


# ---- the sequences ---------------------------------------------------------------------------------

def sequences(data):
    tum = data / "tum_fr1_rpy"
    dino = data / "dinosaur"
    return {
        "tum-calib": dict(folder=tum / "rgb", calib=tum / "intrinsics.yaml", truth=lambda: tum_truth(tum),
                          images=lambda: sorted((tum / "rgb").glob("*.png")), unit="m", fps=30.0),
        "tum-nocalib": dict(folder=tum / "rgb", calib=None, truth=lambda: tum_truth(tum),
                            images=lambda: sorted((tum / "rgb").glob("*.png")), unit="m", fps=30.0),
        "dinosaur": dict(folder=dino, calib=None, truth=lambda: dinosaur_truth(dino),
                         images=lambda: sorted(dino.glob("viff.*.png")), unit="% radius", fps=None),
        "dinosaur-half": dict(folder=None, calib=None, truth=lambda: dinosaur_truth(dino), half_of=dino,
                              images=None, unit="% radius", fps=None),
        "hotel": dict(folder=data / "hotel", calib=None, truth=None,
                      images=lambda: sorted((data / "hotel").glob("*.png"), key=lambda p: int(p.stem.split("seq")[1])),
                      unit="", fps=None),
    }


def half_resolution(src, dst):
    """The dinosaur at half its size, area-averaged (2x2 box: what cv2.INTER_AREA does at 1/2)."""
    from PIL import Image  # only for this row (in scripts/requirements.txt)
    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("viff.*.png")):
        with Image.open(p) as image:
            image.resize((image.width // 2, image.height // 2), Image.BOX).save(dst / p.name)
    return sorted(dst.glob("viff.*.png"))


def format_row(name, who, posed, total, s, seconds, fps_video, unit):
    centre = s["centre_rms"]
    if unit == "% radius" and not math.isnan(centre):
        centre_text = f"{100 * centre:.3f} %"
    elif unit == "m" and not math.isnan(centre):
        centre_text = f"{100 * centre:.1f} cm"
    else:
        centre_text = "-" if math.isnan(centre) else f"{centre:.4f}"
    rate = total / seconds if seconds > 0 else float("nan")
    realtime = f" ({rate / fps_video:.1f}x real time)" if fps_video else ""
    def deg(v):
        return "-" if math.isnan(v) else f"{v:.2f}"
    return (f"| {name} | {who} | {posed}/{total} | {deg(s['rotation_mean_deg'])} | {deg(s['rotation_median_deg'])} | "
            f"{deg(s['rotation_max_deg'])} | {centre_text} | {seconds:.1f} s | {rate:.1f}{realtime} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--parasight", default=str(ROOT / "build" / "clients" / "parasight" / "parasight"))
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--sequences", default="tum-calib,tum-nocalib,dinosaur,dinosaur-half,hotel",
                        help="comma-separated: tum-calib, tum-nocalib, dinosaur, dinosaur-half, hotel")
    parser.add_argument("--no-colmap", action="store_true", help="do not run COLMAP beside ours")
    parser.add_argument("--markdown", help="also write the table to this file")
    parser.add_argument("--keep", help="keep the outputs in this folder (default: a temporary one)")
    parser.add_argument("--no-live", action="store_true",
                        help="skip the live rows (TUM at 30 fps with --free-running, quiet and with one core busy)")
    parser.add_argument("--no-sensitivity", action="store_true",
                        help="skip the sensitivity rows (TUM with its calibration, each of a few settings moved a little)")
    parser.add_argument("--live-runs", type=int, default=3,
                        help="runs of each live condition (the table gives the median and the range)")
    args = parser.parse_args()

    data = Path(args.data)
    if not data.is_dir():
        print(f"real_sequences: {data} is absent: skipped", file=sys.stderr)
        return 77
    colmap = not args.no_colmap and colmap_available("real_sequences")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="parasight-real-"))
    work.mkdir(parents=True, exist_ok=True)
    table = ["| sequence | method | frames posed | rot. mean ° | rot. median ° | rot. max ° | centres (aligned RMS) | time | frames/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    known = sequences(data)
    runs = {}  # name -> (poses, seconds) of the rows above, for the sensitivity table's defaults
    for name in args.sequences.split(","):
        if name not in known:
            print(f"real_sequences: unknown sequence '{name}' (known: {', '.join(known)})", file=sys.stderr)
            return 2
        seq = known[name]
        folder, images = seq["folder"], seq["images"]() if seq["images"] else None
        if name == "dinosaur-half":
            images = half_resolution(seq["half_of"], work / "dinosaur-half-images")
            folder = work / "dinosaur-half-images"
        total = len(images)
        truth = seq["truth"]() if seq["truth"] else {}
        out = work / name
        shutil.rmtree(out, ignore_errors=True)
        poses, seconds, result, report = run_parasight(args.parasight, folder, seq["calib"], out)
        if result.returncode != 0:
            print(f"real_sequences: {name}: parasight failed ({result.returncode}): {result.stderr.strip()[-400:]}",
                  file=sys.stderr)
        if result.returncode == 0:
            runs[name] = (poses, seconds)
        s = score(poses, truth)
        # Segments that never joined are in worlds of their own: the largest is in colmap/ and scored.
        segments = report.get("segments", {}).get("count", 1)
        method = "parasight" if segments <= 1 else f"parasight ({segments} segments, the largest scored)"
        row = format_row(name, method, len(poses), total, s, seconds, seq["fps"], seq["unit"])
        print(row, flush=True)
        table.append(row)
        if colmap and name != "tum-nocalib":  # COLMAP estimates its own intrinsics either way
            cpose, cseconds, models = run_colmap(images, work / (name + "-colmap"))
            s = score(cpose, truth)
            row = format_row(name, f"COLMAP ({models} models)", len(cpose), total, s, cseconds, seq["fps"], seq["unit"])
            print(row, flush=True)
            table.append(row)
    sensitivity_table = []
    if not args.no_sensitivity and (data / "tum_fr1_rpy").is_dir():
        # The same run with one setting moved a little each time: how far the figure above can be
        # trusted as the method's, rather than as one run's.
        tum = data / "tum_fr1_rpy"
        truth = tum_truth(tum)
        sensitivity_table = ["| setting | rot. mean ° | rot. median ° | rot. max ° | rot. mean after the best rotation ° | time |",
                             "|---|---|---|---|---|---|"]
        for extra in ([], ["--keyframe-motion", "2.5"], ["--keyframe-motion", "3.5"], ["--final-iterations", "15"],
                      ["--final-iterations", "30"]):
            if not extra and "tum-calib" in runs:
                poses, seconds = runs["tum-calib"]  # the defaults are the tum-calib row: replays are deterministic
            else:
                out = work / ("tum-sensitivity" + "".join(extra).replace("-", "_"))
                shutil.rmtree(out, ignore_errors=True)
                poses, seconds, result, _ = run_parasight(args.parasight, tum / "rgb", tum / "intrinsics.yaml", out, extra)
                if result.returncode != 0:
                    print(f"real_sequences: sensitivity {' '.join(extra)}: parasight failed ({result.returncode})",
                          file=sys.stderr)
                    continue
            s = score(poses, truth)
            label = " ".join(extra) if extra else "defaults"
            row = (f"| {label} | {s['rotation_mean_deg']:.2f} | {s['rotation_median_deg']:.2f} | {s['rotation_max_deg']:.2f} | "
                   f"{aligned_rotation_mean_deg(poses, truth):.2f} | {seconds:.1f} s |")
            print(row, flush=True)
            sensitivity_table.append(row)
    live_table = []
    if not args.no_live and (data / "tum_fr1_rpy").is_dir():
        tum = data / "tum_fr1_rpy"
        total = len(list((tum / "rgb").glob("*.png")))
        live_table = ["| TUM fr1_rpy at 30 fps, --free-running | runs | frames received | POSE_TRACKING | "
                      "POSE_TRACKING or POSE_ROTATION_ONLY | lost | initialising | latency p50 | latency p99 | "
                      "live rotation error mean | max |",
                      "|---|---|---|---|---|---|---|---|---|---|---|"]

        def spread(values, fmt="{:.0f}", suffix=""):
            """median (min-max) of one figure over the runs."""
            values = sorted(values)
            text = fmt.format(values[len(values) // 2]) + suffix
            return text if len(values) == 1 else f"{text} ({fmt.format(values[0])}-{fmt.format(values[-1])})"

        for label, busy in (("quiet machine", False), ("one core held by a busy loop", True)):
            runs = []
            for i in range(args.live_runs):
                got = run_live(args.parasight, tum / "rgb", tum / "intrinsics.yaml",
                               work / (("tum-live-busy" if busy else "tum-live") + str(i)), busy)
                if got is None:
                    print(f"real_sequences: live run ({label}) failed", file=sys.stderr)
                    continue
                runs.append(got)
            if not runs:
                continue
            lives = [live for live, _, _ in runs]
            tracking = [live["tracking"] for live in lives]
            held = [live["tracking"] + live.get("rotation_only", 0) for live in lives]
            percent = lambda values: f" ({100 * sorted(values)[len(values) // 2] / total:.0f} %)"
            row = (f"| {label} | {len(runs)} | {spread([frames for _, frames, _ in runs])} of {total} | "
                   f"{spread(tracking)}{percent(tracking)} | {spread(held)}{percent(held)} | "
                   f"{spread([live['lost'] for live in lives])} | {spread([live['initialising'] for live in lives])} | "
                   f"{spread([live['latency_p50_ms'] for live in lives], suffix=' ms')} | "
                   f"{spread([live['latency_p99_ms'] for live in lives], suffix=' ms')} | "
                   f"{spread([err[0] for _, _, err in runs], fmt='{:.1f}', suffix='°')} | "
                   f"{spread([err[1] for _, _, err in runs], fmt='{:.1f}', suffix='°')} |")
            print(row, flush=True)
            live_table.append(row)
    if args.markdown:
        import platform
        header = (
            "<!-- generated by bench/real_sequences.py; do not edit by hand -->\n"
            "# parasight on the real sequences, with COLMAP beside it\n\n"
            "Regenerate: `.venv/bin/python bench/real_sequences.py --markdown docs/real-sequences-results.md` "
            "(`../shared/data` beside the project; about 10 minutes, most of it COLMAP's).\n\n"
            "`parasight reconstruct replay:DIR --out OUT` with default settings (`--calib` with the published "
            "calibration on the `tum-calib` row only); COLMAP through pycolmap " + pycolmap_version() + " (SIFT, "
            "sequential matching with overlap 10, incremental mapping, its largest model scored; it estimates its "
            "own intrinsics), both in the same run on this machine (" + platform.machine() + ", " +
            str(os.cpu_count()) + " cores). Rotation errors are relative to the first posed frame; centres after "
            "the least-squares similarity to the ground truth (metres for TUM, % of the turntable's radius for the "
            "dinosaur, whose published cameras are not metric, so their rotations are not scored; the hotel has "
            "no ground truth). `dinosaur-half`: its images at half size (2x2 box average). COLMAP's multi-threaded "
            "matching and mapping differ from run to run here (on TUM one run registered 298 frames in one model, "
            "the next 73 in the largest of 13); parasight's replays are deterministic.\n\n")
        sensitivity_text = ""
        if sensitivity_table:
            sensitivity_text = ("\n## Sensitivity\n\nThe `tum-calib` row again, each time with one setting a little off its "
                                "default (`parasight reconstruct replay:DIR --calib intrinsics.yaml SETTING`). The last column is "
                                "the rotation error after the one rotation between the two worlds that fits every frame best, "
                                "instead of the first frame's: the shape of the rotation path without the first frame's own "
                                "error.\n\n" + "\n".join(sensitivity_table) + "\n")
        live_text = ""
        if live_table:
            live_text = ("\n## Live\n\nThe same 300 TUM frames played at their 30 fps (`?rate=realtime`) with `--free-running` and "
                         "the published calibration: the tracker does not wait for the mapper, frames the pipeline cannot take "
                         "in time are dropped, and each frame's live pose is what a webcam user would see. Latency is from a "
                         "frame's arrival to its pose. The live rotation error is that of the poses a viewer showed (`live.csv`: "
                         "tracking and rotation-only, in the first frame's map segment), relative to the first posed frame, "
                         "against the motion-capture ground truth. Live runs depend on thread timing and differ from run to run: each "
                         "condition is run several times and each figure given as the median over the runs (lowest-highest); "
                         "the percentages are of the 300 frames.\n\n" +
                         "\n".join(live_table) + "\n")
        Path(args.markdown).write_text(header + "\n".join(table) + "\n" + sensitivity_text + live_text)
    print("\n".join(table))
    if sensitivity_table:
        print("\n".join(sensitivity_table))
    if live_table:
        print("\n".join(live_table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
