"""`parasight track`: writes tracks in the layout of the published dinosaur tracks, which this test
reads back with numpy (a reader we did not write), and says what it did in one line."""
import re

import numpy as np

from test_cli import run


def read_tracks(path):
    rows = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.array([[float(v) for v in row] for row in rows])


def test_track_writes_the_published_layout_and_a_summary(parasight, tmp_path):
    out, conf = tmp_path / "tracks.txt", tmp_path / "confidence.txt"
    result = run(parasight, "track", "synthetic:object?frames=15&noise=0.5", "--out", out, "--confidence", conf)
    assert result.returncode == 0, result.stderr
    summary = re.search(r"frames (\d+), tracks (\d+), alive per frame mean ([\d.]+) min (\d+), mean track length ([\d.]+)",
                        result.stdout)
    assert summary, result.stdout
    frames, tracks, _, alive_min, length = summary.groups()
    assert int(frames) == 15 and int(alive_min) >= 250
    xy = read_tracks(out)
    gamma = read_tracks(conf)
    assert xy.shape == (int(tracks), 30) and gamma.shape == (int(tracks), 15)
    seen = ~np.isnan(xy[:, 0::2])
    assert (seen == ~np.isnan(gamma)).all()  # a confidence exactly where there is a position
    assert np.isclose(seen.sum(axis=1).mean(), float(length), atol=0.01)
    assert (seen.sum(axis=0) >= 250).all()
    assert (gamma[~np.isnan(gamma)] > 0).all()
    assert np.nanmax(xy[:, 0::2]) < 640 and np.nanmax(xy[:, 1::2]) < 480


def test_track_on_the_dinosaur_images_gives_at_least_250_per_frame(parasight, tmp_path, shared_data):
    out = tmp_path / "dino.txt"
    result = run(parasight, "track", f"replay:{shared_data / 'dinosaur'}", "--out", out)
    assert result.returncode == 0, result.stderr
    xy = read_tracks(out)
    assert xy.shape[1] == 72
    assert (~np.isnan(xy[:, 0::2])).sum(axis=0).min() >= 250


def test_track_refuses_bad_options_and_unbounded_sources(parasight, tmp_path):
    assert run(parasight, "track", "synthetic:object", "--out", tmp_path / "t", "--window", "12").returncode == 2
    assert run(parasight, "track", "synthetic:object?frames=0", "--out", tmp_path / "t").returncode == 2
    bad = run(parasight, "track", "replay:/nonexistent", "--out", tmp_path / "t")
    assert bad.returncode == 1 and "does not exist" in bad.stderr
