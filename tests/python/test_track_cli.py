"""`parasight track`: writes tracks in the layout of the published dinosaur tracks, which this test
reads back with numpy (a reader we did not write), and says what it did in one line."""
import json
import re
import shutil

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


def hotel_with_a_truncated_frame(shared_data, tmp_path, index=20):
    folder = tmp_path / "hotel"
    shutil.copytree(shared_data / "hotel", folder)
    damaged = folder / f"hotel.seq{index}.png"
    data = damaged.read_bytes()
    damaged.write_bytes(data[: len(data) // 2])
    return folder


def test_a_truncated_image_is_a_named_gap_not_a_renumbering(parasight, shared_data, tmp_path):
    """hotel.seq20.png cut in half: track warns naming the file and leaves column 20 empty (nan),
    so column 21 is still image 21; reconstruct lists frame 20 in report.json and keeps the
    numbering of its poses; ?strict=true makes the damaged file an error (exit 1)."""
    folder = hotel_with_a_truncated_frame(shared_data, tmp_path)
    tracks = tmp_path / "tracks.txt"
    result = run(parasight, "track", "replay:" + str(folder), "-o", tracks)
    assert result.returncode == 0, result.stderr
    assert "frame 20 skipped" in result.stderr and "hotel.seq20.png" in result.stderr, result.stderr
    rows = [line.split() for line in tracks.read_text().splitlines() if line and not line.startswith("#")]
    matrix = np.array([[float(v) for v in row] for row in rows])
    assert matrix.shape[1] == 2 * 51
    assert np.isnan(matrix[:, 40]).all(), "column 20 (the damaged image) must be empty"
    assert (~np.isnan(matrix[:, 42])).sum() > 100, "column 21 holds image 21"

    out = tmp_path / "map"
    result = run(parasight, "reconstruct", "replay:" + str(folder), "--out", out, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert [s["frame"] for s in report["frames_undecodable"]] == [20]
    assert "hotel.seq20.png" in report["frames_undecodable"][0]["why"]
    images = (out / "colmap" / "images.txt").read_text()
    assert "frame_000020" not in images and "frame_000021" in images

    result = run(parasight, "reconstruct", "replay:" + str(folder) + "?strict=true", "--out", tmp_path / "strict")
    assert result.returncode == 1, result.stderr
    assert "stopped early" in result.stderr and "hotel.seq20.png" in result.stderr
