"""The batch runner (parasight_client.batch) on a local Ray cluster: every job's report in one table,
a job that fails once retried and done, a job that always fails reported with its reason."""
import csv
import os
import stat
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_many_reconstructs_on_a_local_ray_cluster_are_collected_and_a_failed_one_is_retried_once(parasight, tmp_path):
    pytest.importorskip("ray", reason="ray is in scripts/requirements.txt: run scripts/dev venv")
    # A parasight that fails the first time it reconstructs the object (as a worker lost mid-job would).
    flaky = tmp_path / "flaky-parasight"
    marker = tmp_path / "failed-once"
    flaky.write_text(f"""#!/bin/sh
case "$2" in
  synthetic:object*) if [ ! -e {marker} ]; then touch {marker}; exit 1; fi ;;
esac
exec {parasight} "$@"
""")
    flaky.chmod(flaky.stat().st_mode | stat.S_IEXEC)
    out = tmp_path / "results"
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "clients", "python"))
    result = subprocess.run([sys.executable, "-m", "parasight_client.batch", "--parasight", str(flaky), "--out", str(out),
                             "--workers", "2", "synthetic:room?frames=20", "synthetic:object?frames=20", "synthetic:nosuch"],
                            capture_output=True, text=True, timeout=600, env=env)
    assert result.returncode == 1, result.stderr  # one job failed twice
    assert "2 of 3 jobs done" in result.stdout
    rows = {r["job"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert len(rows) == 3
    room, obj, bad = (rows[k] for k in sorted(rows))
    assert room["status"] == "ok" and room["attempts"] == "1" and room["frames_posed"] == "20"
    assert obj["status"] == "ok" and obj["attempts"] == "2", obj  # failed once, retried by Ray, done
    assert float(obj["trajectory_rms_percent"]) < 0.1
    assert bad["status"] == "failed" and bad["attempts"] == "2" and "unknown synthetic scene" in bad["error"]
    assert (out / "summary.md").read_text().startswith("# parasight batch: 2 of 3 jobs done")
    assert (out / "summary.svg").read_text().startswith("<svg")
    assert (out / sorted(rows)[0] / "report.json").exists()
