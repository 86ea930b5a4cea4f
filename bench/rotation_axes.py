#!/usr/bin/env python3
"""Where a TUM reconstruction's rotation error comes from: per-axis scale and a camera-frame offset.

Reads the poses a `parasight reconstruct` run wrote (OUT/poses.tum, camera-to-world, time = frame index /
30 for a replay of the image folder) and the sequence's ground truth (groundtruth_frames.tum), and prints:

  - the rotation error relative to the first frame (mean / median / max, degrees), as
    bench/real_sequences.py scores it;
  - per camera axis (x: pitch, y: yaw, z: roll, in the first camera's frame), the least-squares scale of
    our rotation vectors against the ground truth's over the frames turned more than 10 degrees: 1 is
    right, below 1 is turning too little about that axis;
  - the best constant rotation between our camera frame and the ground truth's, and the error left after
    it (a hand-eye offset in the ground truth would show as a large drop here).

  python3 bench/rotation_axes.py OUT            # ../shared/data/tum_fr1_rpy beside the project
  python3 bench/rotation_axes.py OUT --data DIR

Exit code 77 (skipped) when the sequence is absent.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_sequences  # noqa: E402  (quat_to_matrix, tum_truth)


def angle_deg(r):
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def exp_so3(w):
    theta = np.linalg.norm(w)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1 - np.cos(theta)) / theta ** 2 * k @ k


def log_so3(r):
    theta = np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))
    if theta < 1e-9:
        return np.zeros(3)
    return theta / (2 * np.sin(theta)) * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a parasight reconstruct output folder (poses.tum)")
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy")
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second of poses.tum's time column")
    args = parser.parse_args()
    if not (args.data / "groundtruth_frames.tum").exists():
        print(f"rotation_axes: {args.data} is absent, skipped", file=sys.stderr)
        return 77
    truth = real_sequences.tum_truth(args.data)
    ours = {}
    for line in (args.out / "poses.tum").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        v = [float(x) for x in line.split()]
        ours[int(round(v[0] * args.fps))] = real_sequences.quat_to_matrix(v[7], v[4], v[5], v[6])
    frames = sorted(set(ours) & set(truth))
    if len(frames) < 2:
        print("rotation_axes: fewer than two frames in common with the ground truth", file=sys.stderr)
        return 1
    first = frames[0]
    truth_turns = [truth[first][0].T @ truth[f][0] for f in frames]
    our_turns = [ours[first].T @ ours[f] for f in frames]

    def errors(offset):
        return np.array([angle_deg((offset @ g @ offset.T).T @ e) for g, e in zip(truth_turns, our_turns)])

    e = errors(np.eye(3))
    print(f"{len(frames)} frames: rotation error mean {e.mean():.3f} median {np.median(e):.3f} max {e.max():.3f} deg")
    wg = np.array([log_so3(g) for g in truth_turns])
    we = np.array([log_so3(r) for r in our_turns])
    turned = np.linalg.norm(wg, axis=1) > np.radians(10)
    for axis, name in enumerate(("x (pitch)", "y (yaw)", "z (roll)")):
        g, o = wg[turned, axis], we[turned, axis]
        scale = float(o @ g / (g @ g)) if g @ g > 0 else float("nan")
        print(f"  axis {name:10s} scale {scale:.3f}  (ground truth up to {np.degrees(np.abs(wg[:, axis]).max()):.1f} deg)")
    # The constant offset by coordinate descent on the summed squared error (small steps, in degrees).
    offset = np.eye(3)
    for _ in range(200):
        base = (errors(offset) ** 2).sum()
        best = None
        for step in (0.02, 0.01, 0.005, 0.002, 0.001):
            for axis in range(3):
                for sign in (1, -1):
                    w = np.zeros(3)
                    w[axis] = sign * step
                    candidate = exp_so3(w) @ offset
                    cost = (errors(candidate) ** 2).sum()
                    if cost < base and (best is None or cost < best[0]):
                        best = (cost, candidate)
            if best:
                break
        if not best:
            break
        offset = best[1]
    e = errors(offset)
    print(f"  best constant camera-frame offset {angle_deg(offset):.2f} deg: error mean {e.mean():.3f} "
          f"median {np.median(e):.3f} max {e.max():.3f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
