"""Many `parasight reconstruct` runs spread over a Ray cluster, their reports collected into one table.

    python -m parasight_client.batch --parasight build/clients/parasight/parasight --out results \\
        'synthetic:room?frames=300&noise=0.5' replay:../shared/data/hotel ...
    python -m parasight_client.batch --jobs jobs.txt --out results --address auto   # an existing cluster

Each source is one Ray task (one CPU each; `--cpus-per-job` for more) running
`parasight reconstruct SOURCE --out OUT/<job>` with any `--extra` arguments. A job that fails (an exit
code other than 0, or no report.json) is retried once by Ray on any worker. Without `--address` a local
Ray cluster of `--workers` CPUs is started on this machine (Ray's own scheduler spreads the jobs; the
parasight binary and the sources must be reachable at the same paths on every worker of a real
cluster). OUT/summary.csv has one row per job (source, status, attempts, seconds, frames posed,
keyframes, points, reprojection RMS, and the ground-truth errors of synthetic sources), OUT/summary.md
the same with totals, and OUT/summary.svg plots each job's time and frames posed. Each job's
report.json and stderr.log stay in OUT/<job>/. The exit code is 1 when a job failed twice.

A jobs file has one source per line, optionally `name<TAB>source`; '#' starts a comment.
"""
import argparse
import csv
import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

COLUMNS = ["job", "source", "status", "attempts", "seconds", "frames", "frames_posed", "keyframes", "points",
           "rms_reprojection_px", "trajectory_rms_percent", "rotation_mean_deg", "error"]


def job_name(index, source):
    """A folder name from the source: its scheme and last path part, made safe, numbered."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", source.split("?")[0].rstrip("/").split("/")[-1].replace(":", "-"))
    return f"{index:03d}-{stem.strip('-') or 'source'}"


def read_jobs(path):
    jobs = []
    for line in Path(path).read_text().splitlines():
        line = line.split("#", 1)[0].strip() if not line.lstrip().startswith("#") else ""
        if not line:
            continue
        name, _, source = line.partition("\t")
        jobs.append((name.strip(), source.strip()) if source else (None, name.strip()))
    return jobs


def run_one(parasight, source, out_dir, extra, timeout):
    """One reconstruct run; raises on failure (so that Ray retries it). Returns the table row."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    attempts_file = out_dir / "attempts"
    attempts = int(attempts_file.read_text()) + 1 if attempts_file.exists() else 1
    attempts_file.write_text(str(attempts))
    report_path = out_dir / "report.json"
    if report_path.exists():
        report_path.unlink()  # a report left by an earlier attempt must not count for this one
    start = time.monotonic()
    with open(out_dir / "stderr.log", "w") as log:
        result = subprocess.run([str(parasight), "reconstruct", source, "--out", str(out_dir), *extra],
                                stdout=subprocess.DEVNULL, stderr=log, timeout=timeout)
    seconds = time.monotonic() - start
    if result.returncode != 0 or not report_path.exists():
        tail = (out_dir / "stderr.log").read_text().strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"{source}: exit code {result.returncode}: {tail[0]}")
    report = json.loads(report_path.read_text())
    truth = report.get("ground_truth") or {}
    return {"source": source, "status": "ok", "attempts": attempts, "seconds": round(seconds, 2),
            "frames": report.get("frames"), "frames_posed": report.get("frames_posed"),
            "keyframes": report.get("keyframes"), "points": report.get("points"),
            "rms_reprojection_px": report.get("rms_reprojection_px"),
            "trajectory_rms_percent": truth.get("trajectory_rms_percent"),
            "rotation_mean_deg": truth.get("rotation_mean_deg"), "error": ""}


def write_svg(rows, path):
    """Two horizontal bar charts side by side: seconds and the share of frames posed, per job."""
    height = 24 * len(rows) + 60
    longest = max([r["seconds"] or 0 for r in rows] + [1e-9])
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="900" height="{height}" font-family="sans-serif" font-size="12">',
             '<text x="10" y="20" font-weight="bold">seconds per job</text>',
             '<text x="560" y="20" font-weight="bold">frames posed (share of frames)</text>']
    for i, r in enumerate(rows):
        y = 40 + 24 * i
        colour = "#4a7" if r["status"] == "ok" else "#c44"
        width = 300 * (r["seconds"] or 0) / longest
        share = (r["frames_posed"] or 0) / r["frames"] if r.get("frames") else 0
        parts.append(f'<text x="10" y="{y + 12}">{r["job"][:28]}</text>')
        parts.append(f'<rect x="200" y="{y}" width="{width:.1f}" height="16" fill="{colour}"/>')
        parts.append(f'<text x="{205 + width:.1f}" y="{y + 12}">{r["seconds"] or 0:.1f}</text>')
        parts.append(f'<rect x="560" y="{y}" width="{300 * share:.1f}" height="16" fill="{colour}"/>')
        parts.append(f'<text x="{565 + 300 * share:.1f}" y="{y + 12}">{100 * share:.0f} %</text>')
    parts.append("</svg>")
    Path(path).write_text("\n".join(parts) + "\n")


def write_summary(rows, out, wall_seconds, workers):
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in COLUMNS})
    ok = [r for r in rows if r["status"] == "ok"]
    job_seconds = sum(r["seconds"] or 0 for r in ok)
    lines = [f"# parasight batch: {len(ok)} of {len(rows)} jobs done",
             "",
             f"{workers} workers, {wall_seconds:.1f} s wall time for {job_seconds:.1f} s of job time "
             f"({job_seconds / wall_seconds if wall_seconds > 0 else 0:.2f} jobs running on average).",
             "",
             "| job | source | status | attempts | seconds | posed / frames | points | RMS px | trajectory % | rotation deg |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    def fmt(v, f="{:.4g}"):
        return "" if v is None or v == "" else f.format(v)
    for r in rows:
        posed = f"{r['frames_posed']}/{r['frames']}" if r.get("frames") is not None else ""
        lines.append(f"| {r['job']} | `{r['source']}` | {r['status']}{(': ' + r['error']) if r['error'] else ''} | "
                     f"{r['attempts']} | {fmt(r['seconds'], '{:.1f}')} | {posed} | {fmt(r.get('points'))} | "
                     f"{fmt(r.get('rms_reprojection_px'))} | {fmt(r.get('trajectory_rms_percent'))} | {fmt(r.get('rotation_mean_deg'))} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    write_svg(rows, out / "summary.svg")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("sources", nargs="*", help="source URIs (replay:DIR, synthetic:..., a recording)")
    parser.add_argument("--jobs", help="a file of sources, one per line (optionally name<TAB>source)")
    parser.add_argument("--out", required=True, help="results folder (one subfolder per job, summary.*)")
    parser.add_argument("--parasight", default="parasight", help="the parasight program (default: on PATH)")
    parser.add_argument("--extra", default="", help="arguments added to every reconstruct, e.g. '--calib c.yaml'")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="CPUs of the local Ray cluster started without --address (default: this machine's)")
    parser.add_argument("--cpus-per-job", type=float, default=1.0, help="CPUs Ray reserves for each job")
    parser.add_argument("--address", help="an existing Ray cluster ('auto' or host:port) instead of a local one")
    parser.add_argument("--timeout", type=float, default=3600, help="seconds before a job is killed (then retried)")
    args = parser.parse_args(argv)

    jobs = [(None, s) for s in args.sources] + (read_jobs(args.jobs) if args.jobs else [])
    if not jobs:
        parser.error("give sources or --jobs")
    try:
        import ray
    except ImportError:
        print("parasight batch: Ray is not installed (pip install 'ray>=2.9')", file=sys.stderr)
        return 2
    parasight = Path(args.parasight)
    if parasight.parent != Path(".") or parasight.exists():
        parasight = parasight.resolve()
        if not parasight.exists():
            print(f"parasight batch: {args.parasight} does not exist", file=sys.stderr)
            return 2
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    extra = shlex.split(args.extra)

    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    workers = int(ray.cluster_resources().get("CPU", args.workers))
    task = ray.remote(num_cpus=args.cpus_per_job, max_retries=1, retry_exceptions=True)(run_one)

    start = time.monotonic()
    names = [name or job_name(i, source) for i, (name, source) in enumerate(jobs)]
    pending = {task.remote(str(parasight), source, str(out / name), extra, args.timeout): (name, source)
               for name, (_, source) in zip(names, jobs)}
    rows = {}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        name, source = pending.pop(done[0])
        try:
            row = ray.get(done[0])
        except Exception as e:  # failed twice: the row says why
            attempts_file = out / name / "attempts"
            attempts = int(attempts_file.read_text()) if attempts_file.exists() else 0
            message = str(e).strip().splitlines()
            row = {"source": source, "status": "failed", "attempts": attempts, "seconds": None,
                   "error": next((l for l in reversed(message) if source in l), message[-1] if message else "")[:200]}
        row["job"] = name
        rows[name] = row
        print(f"parasight batch: {len(rows)}/{len(names)} {name}: {row['status']}"
              f"{'' if row['status'] == 'ok' else ' (' + row['error'] + ')'}", file=sys.stderr, flush=True)
    wall = time.monotonic() - start
    ray.shutdown()
    ordered = [rows[n] for n in names]
    write_summary(ordered, out, wall, workers)
    failed = sum(r["status"] != "ok" for r in ordered)
    print(f"{len(ordered) - failed} of {len(ordered)} jobs done in {wall:.1f} s on {workers} workers -> {out / 'summary.md'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
