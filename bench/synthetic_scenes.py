#!/usr/bin/env python3
"""parasight on the synthetic camera's three scenes, against their ground truth, with COLMAP beside it.

    .venv/bin/python bench/synthetic_scenes.py --markdown docs/synthetic-results.md

For each scene (object, room, terrain; 300 frames, 0.5 grey levels of noise, seed 0, default
settings everywhere):
  - parasight on the synthetic source itself (`parasight reconstruct 'synthetic:SCENE?...'`, the
    camera's own intrinsics), scored by its report.json against the camera's exact poses and surface:
    trajectory RMS after a similarity (% of the scene's size), mean rotation error, median point
    error, frames per second;
  - the same frames rendered to PNG files (`parasight synth`), then `parasight reconstruct
    replay:DIR --calib DIR/intrinsics.yaml` (what a user's recorded footage goes through) and, when
    pycolmap is importable, COLMAP on the same files (SIFT, sequential matching with overlap 10,
    incremental mapping, its largest model), both scored alike against groundtruth.tum: rotation
    relative to the first posed frame, camera centres after a similarity (% of the trajectory's
    extent).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_sequences as rs  # noqa: E402  (the scoring and the COLMAP runner are shared)

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["object", "room", "terrain"]


def synth_truth(folder):
    """groundtruth.tum of `parasight synth` (one line per frame, in frame order; time in seconds):
    {frame: (world_from_cam R, centre)}."""
    truth = {}
    rows = [line for line in (folder / "groundtruth.tum").read_text().splitlines() if line.strip() and not line.startswith("#")]
    for frame, line in enumerate(rows):
        v = [float(x) for x in line.split()]
        qx, qy, qz, qw = v[4:8]
        truth[frame] = (rs.quat_to_matrix(qw, qx, qy, qz), np.array(v[1:4]))
    return truth


def extent(truth):
    centres = np.array([c for _, c in truth.values()])
    return float(np.linalg.norm(centres.max(0) - centres.min(0)))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--parasight", default=str(ROOT / "build" / "clients" / "parasight" / "parasight"))
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--no-colmap", action="store_true", help="do not run COLMAP beside ours")
    parser.add_argument("--markdown", help="also write the table to this file")
    parser.add_argument("--keep", help="keep the outputs in this folder (default: a temporary one)")
    args = parser.parse_args()
    colmap = not args.no_colmap and rs.colmap_available("synthetic_scenes")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="parasight-synthetic-"))
    work.mkdir(parents=True, exist_ok=True)
    source_rows = ["| scene | frames posed | trajectory RMS (max), % of the scene | rotation mean / max ° | point error median (p90), % | frames/s | live pose tracking |",
                   "|---|---|---|---|---|---|---|"]
    file_rows = ["| scene | method | frames posed | rot. mean ° | rot. max ° | centres (aligned RMS), % of the path | time | frames/s |",
                 "|---|---|---|---|---|---|---|---|"]
    for scene in args.scenes.split(","):
        if scene not in SCENES:
            print(f"synthetic_scenes: unknown scene '{scene}' (known: {', '.join(SCENES)})", file=sys.stderr)
            return 2
        uri = f"synthetic:{scene}?frames={args.frames}&noise=0.5"
        out = work / f"{scene}-source"
        shutil.rmtree(out, ignore_errors=True)
        start = time.monotonic()
        result = subprocess.run([args.parasight, "reconstruct", uri, "--out", str(out)], capture_output=True, text=True)
        if result.returncode != 0:
            print(f"synthetic_scenes: {uri}: parasight failed: {result.stderr.strip()[-400:]}", file=sys.stderr)
            continue
        report = json.loads((out / "report.json").read_text())
        g = report["ground_truth"]
        row = (f"| {scene} | {report['frames_posed']}/{report['frames']} | {g['trajectory_rms_percent']:.4f} "
               f"({g['trajectory_max_percent']:.4f}) | {g['rotation_mean_deg']:.3f} / {g['rotation_max_deg']:.3f} | "
               f"{g['point_median_percent']:.3f} ({g['point_p90_percent']:.2f}) | {report['frames_per_second']:.1f} | "
               f"{g['live_pose']['frames']}/{report['frames']} |")
        print(row, f"({time.monotonic() - start:.1f} s)", flush=True)
        source_rows.append(row)

        files = work / f"{scene}-files"
        shutil.rmtree(files, ignore_errors=True)
        subprocess.run([args.parasight, "synth", scene, "--frames", str(args.frames), "--noise", "0.5", "--out", str(files)],
                       check=True, capture_output=True)
        truth = synth_truth(files)
        images = sorted(files.glob("*.png"))
        size = extent(truth)

        def file_row(who, poses, seconds):
            s = rs.score(poses, truth)
            centre = s["centre_rms"]
            centre_text = "-" if math.isnan(centre) else f"{100 * centre / size:.3f}"
            deg = lambda v: "-" if math.isnan(v) else f"{v:.3f}"  # noqa: E731
            return (f"| {scene} | {who} | {len(poses)}/{len(images)} | {deg(s['rotation_mean_deg'])} | "
                    f"{deg(s['rotation_max_deg'])} | {centre_text} | {seconds:.1f} s | {len(images) / seconds:.1f} |")

        poses, seconds, result, _ = rs.run_parasight(args.parasight, files, files / "intrinsics.yaml", work / f"{scene}-replay")
        if result.returncode != 0:
            print(f"synthetic_scenes: replay of {scene}: parasight failed: {result.stderr.strip()[-400:]}", file=sys.stderr)
        row = file_row("parasight", poses, seconds)
        print(row, flush=True)
        file_rows.append(row)
        if colmap:
            cposes, cseconds, models = rs.run_colmap(images, work / f"{scene}-colmap")
            row = file_row(f"COLMAP ({models} models)", cposes, cseconds)
            print(row, flush=True)
            file_rows.append(row)

    if args.markdown:
        text = ["<!-- generated by bench/synthetic_scenes.py; do not edit by hand -->",
                "# parasight on the synthetic scenes" + (", with COLMAP beside it" if colmap else ""), "",
                "Regenerate: `.venv/bin/python bench/synthetic_scenes.py --markdown docs/synthetic-results.md` "
                "(2 minutes with `--no-colmap`; COLMAP takes about 20 minutes a scene here). Each scene: 300 frames of 640x480 with 0.5 grey levels "
                "of noise, seed 0 (docs/synthetic-camera.md); default settings everywhere; one run on this machine "
                f"(x86_64, {os.cpu_count()} cores).", "",
                "## From the synthetic source", "",
                "`parasight reconstruct 'synthetic:SCENE?frames=300&noise=0.5' --out OUT`: the camera's own intrinsics, "
                "frames in lockstep with the mapper; errors from report.json against the camera's exact poses "
                "(trajectory after a similarity, in % of the scene's size) and surface.", "",
                *source_rows, "",
                "## From the rendered files" + (", beside COLMAP" if colmap else ""), "",
                "The same frames written by `parasight synth SCENE --noise 0.5`, then `parasight reconstruct replay:DIR "
                "--calib DIR/intrinsics.yaml`" + (
                    f" and COLMAP through pycolmap {rs.pycolmap_version()} (SIFT, sequential matching with overlap 10, "
                    "incremental mapping, its largest model; it estimates its own intrinsics) on the same files" if colmap else
                    " (this run without COLMAP: `--no-colmap`)") +
                ", scored against groundtruth.tum: rotation relative to the first posed frame, camera centres after the "
                "least-squares similarity in % of the path's extent.", "",
                *file_rows, ""]
        Path(args.markdown).write_text("\n".join(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
