"""The parasight command: every subcommand explains itself, and `synth` writes files that other
tools can read (PNG, TUM, OpenCV calibration YAML, PLY) and that agree with each other."""
import math
import re
import struct
import subprocess
import zlib

import numpy as np
import pytest

SUBCOMMANDS = ["sources", "info", "record", "track", "factorize", "reconstruct", "subscribe", "export", "demo", "synth", "calibrate"]


def run(exe, *args, timeout=300):
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=timeout)


def test_version_and_top_level_help_list_every_subcommand(parasight):
    version = run(parasight, "--version")
    assert version.returncode == 0
    assert re.match(r"parasight \d+\.\d+\.\d+", version.stdout)
    top = run(parasight, "--help")
    assert top.returncode == 0
    for name in SUBCOMMANDS:
        assert name in top.stdout


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_each_subcommand_has_help(parasight, name):
    result = run(parasight, name, "--help")
    assert result.returncode == 0
    assert len(result.stdout.strip().splitlines()) >= 2


def test_bad_arguments_give_a_usage_error_not_a_crash(parasight):
    assert run(parasight, "synth", "castle", "--out", "/tmp/x").returncode != 0
    bad = run(parasight, "info", "synthetic:room?nosie=1")
    assert bad.returncode == 2
    assert "nosie" in bad.stderr
    assert run(parasight, "frobnicate").returncode != 0


def read_png_grey(path):
    """A minimal PNG reader for 8-bit greyscale, non-interlaced images (what synth writes)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, colour, _, _, interlace = header
    assert (depth, colour, interlace) == (8, 0, 0)
    raw = zlib.decompress(idat)
    rows, prev = [], bytearray(width)
    for y in range(height):
        kind, line = raw[y * (width + 1)], bytearray(raw[y * (width + 1) + 1:(y + 1) * (width + 1)])
        for x in range(width):
            a = line[x - 1] if x else 0
            b, c = prev[x], (prev[x - 1] if x else 0)
            if kind == 1:
                line[x] = (line[x] + a) & 255
            elif kind == 2:
                line[x] = (line[x] + b) & 255
            elif kind == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(height, width)


def parse_opencv_matrix(text, name):
    block = text.split(name + ":", 1)[1]
    rows = int(re.search(r"rows:\s*(\d+)", block).group(1))
    cols = int(re.search(r"cols:\s*(\d+)", block).group(1))
    values = re.search(r"data:\s*\[([^\]]*)\]", block).group(1)
    return np.array([float(v) for v in values.replace("\n", " ").split(",")]).reshape(rows, cols)


def quaternion_to_matrix(qx, qy, qz, qw):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])


def test_synth_writes_frames_trajectory_calibration_and_points_that_agree(parasight, tmp_path):
    out = tmp_path / "object"
    result = run(parasight, "synth", "object", "--frames", 12, "--out", out, "--noise", 0.5, "--seed", 3,
                 "--width", 320, "--height", 240, "--points", 3000)
    assert result.returncode == 0, result.stderr
    pngs = sorted(out.glob("*.png"))
    assert [p.name for p in pngs] == [f"{i:06d}.png" for i in range(12)]
    image = read_png_grey(pngs[0])
    assert image.shape == (240, 320)
    assert image.std() > 20, "frames should be textured, not flat"

    # groundtruth.tum: 12 poses at 1/30 s, unit quaternions, camera-to-world.
    lines = [l for l in (out / "groundtruth.tum").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == 12
    poses = np.array([[float(v) for v in l.split()] for l in lines])
    assert np.allclose(np.diff(poses[:, 0]), 1 / 30, atol=1e-6)
    assert np.allclose(np.linalg.norm(poses[:, 4:8], axis=1), 1.0, atol=1e-6)
    assert np.all(np.linalg.norm(np.diff(poses[:, 1:4], axis=0), axis=1) > 1e-3), "the camera moves"

    # intrinsics.yaml: OpenCV's layout.
    calib = (out / "intrinsics.yaml").read_text()
    assert calib.startswith("%YAML:1.0")
    assert "image_width: 320" in calib and "image_height: 240" in calib
    k = parse_opencv_matrix(calib, "camera_matrix")
    assert k.shape == (3, 3) and abs(k[0, 2] - 159.5) < 1e-9 and abs(k[1, 2] - 119.5) < 1e-9
    assert parse_opencv_matrix(calib, "distortion_coefficients").shape == (1, 5)

    # points.ply: the scene's surface; with the first pose and K, many points project into the
    # first image (the camera looks at the scene).
    ply = (out / "points.ply").read_text().splitlines()
    count = int(next(l for l in ply if l.startswith("element vertex")).split()[-1])
    body = ply[ply.index("end_header") + 1:]
    assert count == 3000 and len(body) == 3000
    points = np.array([[float(v) for v in l.split()[:3]] for l in body])
    t, q = poses[0, 1:4], poses[0, 4:8]
    world_from_cam = quaternion_to_matrix(*q)
    cam = (points - t) @ world_from_cam  # R^T (X - t), row-wise
    front = cam[:, 2] > 0
    u = k[0, 0] * cam[front, 0] / cam[front, 2] + k[0, 2]
    v = k[1, 1] * cam[front, 1] / cam[front, 2] + k[1, 2]
    inside = (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
    assert inside.sum() > 300
    assert (out / "source.txt").read_text().startswith("synthetic:object?frames=12&seed=3")


def test_synth_is_deterministic_for_a_seed(parasight, tmp_path):
    for name in ("a", "b"):
        assert run(parasight, "synth", "terrain", "--frames", 2, "--out", tmp_path / name, "--noise", 1,
                   "--width", 160, "--height", 120, "--points", 10).returncode == 0
    for frame in ("000000.png", "000001.png"):
        assert (tmp_path / "a" / frame).read_bytes() == (tmp_path / "b" / frame).read_bytes()


def test_synth_writes_poelman_distortion_into_the_calibration(parasight, tmp_path):
    result = run(parasight, "synth", "room", "--frames", 1, "--out", tmp_path, "--kappa", 0.1,
                 "--width", 160, "--height", 120, "--points", 10)
    assert result.returncode == 0, result.stderr
    calib = (tmp_path / "intrinsics.yaml").read_text()
    assert "distortion_model: poelman3d" in calib
    assert math.isclose(float(re.search(r"kappa:\s*([-0-9.e]+)", calib).group(1)), 0.1)


def test_synth_renders_a_blackout_and_refuses_a_malformed_stretch_by_name(parasight, tmp_path):
    result = run(parasight, "synth", "object", "--frames", 3, "--out", tmp_path / "gap", "--blackout", "1:1",
                 "--width", 160, "--height", 120, "--points", 10)
    assert result.returncode == 0, result.stderr
    assert "blackout=1:1" in (tmp_path / "gap" / "source.txt").read_text()
    sizes = [(tmp_path / "gap" / f"{i:06d}.png").stat().st_size for i in range(3)]
    assert sizes[1] * 5 < min(sizes[0], sizes[2]), sizes  # one flat black frame between two textured ones
    bad = run(parasight, "synth", "object", "--frames", 3, "--out", tmp_path / "bad", "--whip", "10")
    assert bad.returncode != 0 and "whip" in bad.stderr, bad.stderr


def test_info_describes_the_synthetic_source(parasight):
    result = run(parasight, "info", "synthetic:terrain?frames=90&fps=15&width=320&height=240")
    assert result.returncode == 0, result.stderr
    assert "GREY 320x240" in result.stdout
    assert "15.000 fps" in result.stdout
    assert re.search(r"frames:\s+90", result.stdout)


def test_demo_runs_the_live_pipeline_and_reports_frames_per_second_and_the_map(parasight, tmp_path):
    result = run(parasight, "demo", "--source", "synthetic:room?frames=60&width=320&height=240", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    match = re.search(r"demo: 60/60 frames, ([0-9.]+) fps", result.stderr)
    assert match, result.stderr
    assert float(match.group(1)) > 0
    summary = re.search(r"60 frames in [0-9.]+ s; map of (\d+) cameras and (\d+) points from (\d+) blocks; "
                        r"live pose tracking in (\d+) frames", result.stderr)
    assert summary, result.stderr
    cameras, points, blocks, tracking = map(int, summary.groups())
    assert cameras >= 20 and points >= 100 and blocks >= 1 and tracking >= 10
    assert "element vertex" in (tmp_path / "points.ply").read_text()


def test_the_readme_demo_step_runs_the_built_demo(build_dir):
    # `scripts/dev all-demo` ends with this step; run it alone on a short source.
    from conftest import ROOT
    env = dict(__import__("os").environ, PARASIGHT_BUILD_DIR=str(build_dir),
               DEMO_ARGS="--source synthetic:room?frames=5&width=64&height=48")
    result = subprocess.run([str(ROOT / "scripts" / "dev"), "demo"], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert "demo: 5/5 frames" in result.stderr


def test_usage_errors_exit_2_in_both_programs_and_help_says_so(parasight, parasightd, tmp_path):
    """One exit code per class: an unknown flag, a missing file or a bad value is a usage error (2),
    whichever of CLI11's own codes (105, 106, 109) the parser raised; --help exits 0 and lists them."""
    for command in ([parasight, "reconstruct", "--bogus"], [parasight, "nosuchcommand"],
                    [parasight, "reconstruct", "--tracks", tmp_path / "missing.txt", "--out", tmp_path / "o"],
                    [parasightd, "--bogus"], [parasightd, "--config", tmp_path / "missing.yaml"]):
        result = subprocess.run([str(c) for c in command], capture_output=True, text=True, timeout=30)
        assert result.returncode == 2, (command, result.returncode, result.stderr)
    for program in (parasight, parasightd):
        result = subprocess.run([str(program), "--help"], capture_output=True, text=True, timeout=30)
        assert result.returncode == 0 and "Exit codes: 0 done; 1 a runtime failure" in result.stdout


# Flags whose every value means something: a seed, a lens coefficient (the lens model itself refuses
# one that folds inside the image), a reference RMS given to compare against.
FLAGS_WITHOUT_LIMITS = {("synth", "--k1"), ("synth", "--k2"), ("synth", "--kappa"), ("factorize", "--seed")}
RANGED = re.compile(r"^\s+(?:-\w,)?(--[\w-]+) (INT|UINT|FLOAT):(?:INT|UINT|FLOAT) in \[(-?[\d.e+]+) - (-?[\d.e+]+)\]")
NUMERIC = re.compile(r"^\s+(?:-\w,)?(--[\w-]+) (INT|UINT|FLOAT)\b(:\S+)?")
ALL_SUBCOMMANDS = SUBCOMMANDS + ["session", "render-path"]


def numeric_flags(parasight, sub):
    """(flag, type, validator text or None, the help line) for each numeric option of `sub`."""
    flags = []
    for line in run(parasight, sub, "--help").stdout.splitlines():
        m = NUMERIC.match(line)
        if m:
            flags.append((m.group(1), m.group(2), m.group(3), line))
    return flags


@pytest.mark.parametrize("sub", ALL_SUBCOMMANDS)
def test_every_numeric_flag_states_its_limits_in_help(parasight, sub):
    unlimited = [line.strip() for flag, _, validator, line in numeric_flags(parasight, sub)
                 if validator is None and (sub, flag) not in FLAGS_WITHOUT_LIMITS]
    assert not unlimited, f"{sub}: numeric flags without a range or sign check: {unlimited}"


@pytest.mark.parametrize("sub", ALL_SUBCOMMANDS)
def test_every_ranged_flag_refuses_a_value_outside_its_range_and_names_the_flag(parasight, sub, tmp_path):
    help_text = run(parasight, sub, "--help").stdout
    ranged = [m for m in map(RANGED.match, help_text.splitlines()) if m]
    out = ["--out", tmp_path / "never"] if "--out" in help_text else []
    for m in ranged:
        flag, kind, lo, hi = m.group(1), m.group(2), float(m.group(3)), float(m.group(4))
        outside = [hi + 1, lo - 1] if kind in ("INT", "UINT") else [hi * 2 + 1, lo - 1]
        for value in outside:
            if kind == "UINT" and value < 0:
                continue
            text = str(int(value)) if kind in ("INT", "UINT") else repr(value)
            # No output is written: the flags are checked before anything runs.
            result = run(parasight, sub, f"{flag}={text}", *out, timeout=60)
            assert result.returncode == 2, (sub, flag, text, result.returncode, result.stderr)
            assert flag in result.stderr and "not in range" in result.stderr, (sub, flag, text, result.stderr)
            assert not (tmp_path / "never").exists(), (sub, flag)
