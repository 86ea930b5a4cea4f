#!/usr/bin/env python3
"""The batch runner on 20 sequences (the synthetic scenes with several seeds and the shared real
sequences, when ../shared/data is there): wall time on a local Ray cluster of 2 workers against the
same jobs one after another (1 worker), in the same run.

  .venv/bin/python bench/batch_speedup.py [--parasight build/clients/parasight/parasight] [--workers 2]

Prints both wall times, their ratio, and where the summaries are.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def jobs(data):
    out = []
    for scene in ("room", "object", "terrain", "board"):
        for seed in range(4 if scene != "board" else 2):
            out.append(f"synthetic:{scene}?frames=120&noise=0.5&seed={seed}")
    if data.is_dir():
        out += [f"replay:{data / 'hotel'}", f"replay:{data / 'dinosaur'}"]
        out += [f"synthetic:room?frames=120&noise=0.5&seed={s}" for s in (4, 5, 6, 7, 8, 9)]
    else:
        out += [f"synthetic:room?frames=120&noise=0.5&seed={s}" for s in (4, 5, 6, 7, 8, 9)]
    return out[:20]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parasight", default=str(ROOT / "build" / "clients" / "parasight" / "parasight"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=None, help="where the two batches write (default: a temporary folder)")
    args = parser.parse_args()
    sources = jobs(ROOT.parent / "shared" / "data")
    base = Path(args.out or tempfile.mkdtemp(prefix="parasight-batch-"))
    walls = {}
    for workers in (1, args.workers):
        out = base / f"workers-{workers}"
        start = time.monotonic()
        result = subprocess.run([sys.executable, "-m", "parasight_client.batch", "--parasight", args.parasight,
                                 "--out", str(out), "--workers", str(workers), *sources],
                                env=dict(os.environ, PYTHONPATH=str(ROOT / "clients" / "python")),
                                capture_output=True, text=True)
        walls[workers] = time.monotonic() - start
        print(f"{len(sources)} jobs on {workers} worker(s): {walls[workers]:.1f} s wall, exit {result.returncode} -> {out / 'summary.md'}")
        if result.returncode != 0:
            print(result.stderr[-2000:], file=sys.stderr)
    print(f"ratio {args.workers} workers / 1 worker: {walls[args.workers] / walls[1]:.2f}")


if __name__ == "__main__":
    main()
