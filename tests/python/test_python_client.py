"""The Python client package: its generated code matches proto/parasight.proto, it installs with pip,
and it receives a pose for every frame from a running parasightd."""
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "clients" / "python"


def test_generated_code_is_up_to_date(tmp_path):
    if shutil.which("protoc") is None:
        pytest.skip("protoc is not installed")
    subprocess.run(["protoc", f"--proto_path={ROOT / 'proto'}", f"--python_out={tmp_path}", str(ROOT / "proto" / "parasight.proto")],
                   check=True)
    assert (tmp_path / "parasight_pb2.py").read_text() == (PACKAGE / "parasight_client" / "parasight_pb2.py").read_text(), \
        "regenerate: protoc --proto_path=proto --python_out=clients/python/parasight_client proto/parasight.proto"


def test_the_package_installs_and_its_client_streams_poses(build_dir, tmp_path):
    target = tmp_path / "site"
    source = tmp_path / "package"  # a copy: building in place would leave build/ and egg-info in the tree
    shutil.copytree(PACKAGE, source)
    install = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                              "--target", str(target), str(source)], capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    sock = tmp_path / "d.sock"
    daemon = subprocess.Popen([str(build_dir / "daemon" / "parasightd"), "--source",
                               "synthetic:room?frames=120&rate=realtime&width=320&height=240", "--listen", f"unix:{sock}",
                               "--exit-when-done"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        end = time.time() + 20
        while not sock.exists() and time.time() < end:
            time.sleep(0.02)
        env = dict(os.environ, PYTHONPATH=str(target))
        example = subprocess.run([sys.executable, "-m", "parasight_client.example", "--socket", str(sock), "--map"], env=env,
                                 capture_output=True, text=True, timeout=60)
        assert example.returncode == 0, example.stderr
        lines = example.stdout.splitlines()
        maps = [line.split() for line in lines if line.startswith("map ")]
        lines = [line for line in lines if not line.startswith("map ")]
        deltas = [m for m in maps if m[2] != "snapshot"]
        assert len(deltas) >= 2, "the map as it grows"
        versions = [int(m[1]) for m in deltas]
        assert versions == list(range(versions[0], versions[0] + len(deltas))), "versions follow each other"
        frames = [int(line.split()[0]) for line in lines]
        assert frames and frames[-1] == 119
        assert frames == list(range(frames[0], 120)), "a pose for every frame while connected"
        statuses = [line.split()[2] for line in lines]
        assert statuses[0] == "POSE_INITIALISING" and set(statuses) <= {"POSE_INITIALISING", "POSE_TRACKING", "POSE_LOST"}
    finally:
        daemon.wait(timeout=30)
    assert daemon.returncode == 0
