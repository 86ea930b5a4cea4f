"""`parasight factorize`: reads the lrmf matrix format, prints the RMS, and with --json the fields
other tools rely on; malformed input gives a clear error."""
import json
import subprocess

import numpy as np


def run(exe, *args, timeout=300):
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def write_matrix(path, values):
    rows, cols = values.shape
    lines = [f"{rows} {cols}"] + [" ".join("nan" if np.isnan(v) else repr(float(v)) for v in row) for row in values]
    path.write_text("\n".join(lines) + "\n")


def test_an_exact_low_rank_matrix_with_missing_entries_factorizes_to_zero_rms(parasight, tmp_path):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 2)) @ rng.normal(size=(2, 50))
    x[rng.random(x.shape) < 0.4] = np.nan
    write_matrix(tmp_path / "m.txt", x)
    result = run(parasight, "factorize", tmp_path / "m.txt", "--rank", 2, "--starts", 3, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("rms", "nnz", "iterations", "seconds", "starts_reaching_best"):
        assert key in report
    assert report["nnz"] == int(np.isfinite(x).sum())
    assert report["rms"] < 1e-6
    assert report["starts_reaching_best"] == 3
    assert len(report["per_start"]) == 3


def test_both_solvers_print_the_rms_line(parasight, tmp_path):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(12, 3)) @ rng.normal(size=(3, 30)) + 0.01 * rng.normal(size=(12, 30))
    write_matrix(tmp_path / "m.txt", x)
    for solver in ("varpro", "alternation"):
        result = run(parasight, "factorize", tmp_path / "m.txt", "--rank", 3, "--solver", solver)
        assert result.returncode == 0, result.stderr
        assert result.stdout.startswith("rms ")
        assert float(result.stdout.split()[1]) < 0.02


def test_malformed_matrices_are_rejected_with_a_reason(parasight, tmp_path):
    (tmp_path / "short.txt").write_text("3 3\n1 2 3\n4 5\n")
    result = run(parasight, "factorize", tmp_path / "short.txt", "--rank", 1)
    assert result.returncode == 2
    assert "ended at row" in result.stderr
    (tmp_path / "sparse.txt").write_text("3 4\n1 nan nan nan\n1 2 3 4\n1 2 3 4\n")
    result = run(parasight, "factorize", tmp_path / "sparse.txt", "--rank", 2)
    assert result.returncode == 2
    assert "row 0" in result.stderr
    assert run(parasight, "factorize", tmp_path / "missing.txt", "--rank", 2).returncode == 2


def test_dino_trimmed_reaches_its_best_known_optimum(parasight, shared_data):
    result = run(parasight, "factorize", shared_data / "lrmf" / "dino_trimmed.txt", "--rank", 4, "--json")
    assert result.returncode == 0, result.stderr
    assert abs(json.loads(result.stdout)["rms"] - 1.084673) < 1e-5


def close_range_tracks(rng, frames=12, points=60, distance=3.0, focal=500.0, missing=0.2):
    """A cube of points seen from `distance` times its half-size by cameras on an arc looking at it,
    projected exactly (640x480, principal point at the centre): 2 rows per frame, x then y."""
    cube = rng.uniform(-1, 1, size=(points, 3))
    rows = np.full((2 * frames, points), np.nan)
    for f in range(frames):
        angle = np.radians(-20 + 40 * f / (frames - 1))
        r = np.array([[np.cos(angle), 0, -np.sin(angle)], [0, 1, 0], [np.sin(angle), 0, np.cos(angle)]])
        x = (r @ cube.T).T + np.array([0, 0, distance])
        rows[2 * f] = focal * x[:, 0] / x[:, 2] + 319.5
        rows[2 * f + 1] = focal * x[:, 1] / x[:, 2] + 239.5
    hidden = rng.random((frames, points)) < missing
    hidden[0] = False  # every point in the first frame (the depth-shape reference)
    rows[0::2][hidden] = np.nan
    rows[1::2][hidden] = np.nan
    return rows


def test_a_close_range_block_is_recovered_exactly_by_projective_factorization_and_not_by_paraperspective(parasight, tmp_path):
    write_matrix(tmp_path / "tracks.txt", close_range_tracks(np.random.default_rng(3)))
    rms = {}
    for model in ("paraperspective", "projective", "depth-shape"):
        out = tmp_path / model
        result = run(parasight, "factorize", "--model", model, tmp_path / "tracks.txt", "--focal", 500,
                     "--image-size", "640x480", "--json", "--out", out)
        assert result.returncode == 0, result.stdout + result.stderr
        report = json.loads(result.stdout)
        assert report["model"] == model and report["frames"] == 12 and report["points"] == 60
        rms[model] = report["rms_px"]
        poses = [line for line in (out / "poses.tum").read_text().splitlines() if not line.startswith("#")]
        assert len(poses) == 12
    assert rms["projective"] < 1e-3 and rms["depth-shape"] < 1e-3, rms
    assert rms["paraperspective"] > 100 * rms["projective"], rms


def test_a_model_wants_two_rows_per_frame(parasight, tmp_path):
    write_matrix(tmp_path / "odd.txt", np.ones((5, 8)))
    result = run(parasight, "factorize", "--model", "projective", tmp_path / "odd.txt")
    assert result.returncode == 2
    assert "two rows (x, y) per frame" in result.stderr


def test_projective_factorization_finds_the_focal_length_of_a_close_range_block(parasight, tmp_path):
    # A wrong focal length leaves the projective fit exact but the metric normalization inconsistent:
    # the search over it lands on the camera's own.
    write_matrix(tmp_path / "tracks.txt", close_range_tracks(np.random.default_rng(4)))
    result = run(parasight, "factorize", "--model", "projective", tmp_path / "tracks.txt", "--image-size", "640x480", "--json")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert abs(report["focal_px"] / 500 - 1) < 0.01, report
    assert report["rms_px"] < 0.01, report
