"""The systemd units the build generates pass `systemd-analyze verify` with no complaint about them
(the tool exits 0 even for unknown keys, so its messages are checked too), and carry the hardening
the daemon is meant to run with."""
import re
import shutil
import subprocess

import pytest


def test_units_verify_cleanly(build_dir, tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    service = (build_dir / "systemd" / "parasightd@.service").read_text()
    socket = (build_dir / "systemd" / "parasightd@.socket").read_text()
    # Point ExecStart at this build's daemon: verify checks that the binary exists.
    start = next(line for line in service.splitlines() if line.startswith("ExecStart="))
    installed = start.split("=", 1)[1].split()[0]
    (tmp_path / "parasightd@.service").write_text(service.replace(installed, str(build_dir / "daemon" / "parasightd")))
    (tmp_path / "parasightd@.socket").write_text(socket)
    (tmp_path / "parasightd-viewer@.socket").write_text((build_dir / "systemd" / "parasightd-viewer@.socket").read_text())
    result = subprocess.run(["systemd-analyze", "verify", "parasightd@ci.service", "parasightd@ci.socket",
                             "parasightd-viewer@ci.socket"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    complaints = [line for line in (result.stdout + result.stderr).splitlines() if "parasightd" in line]
    assert result.returncode == 0 and not complaints, result.stdout + result.stderr


def test_the_service_exposes_little_to_systemd_analyze_security(build_dir, tmp_path):
    """`systemd-analyze security` scores what a compromised daemon could reach (10 = everything);
    the unit must stay at or under 2.5: no capabilities, a system-call allow list, no kernel logs,
    clock or hostname, /proc limited to its own processes, IP to localhost, umask 0027."""
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    service = (build_dir / "systemd" / "parasightd@.service").read_text()
    start = next(line for line in service.splitlines() if line.startswith("ExecStart="))
    installed = start.split("=", 1)[1].split()[0]
    (tmp_path / "parasightd@.service").write_text(service.replace(installed, str(build_dir / "daemon" / "parasightd")))
    (tmp_path / "parasightd@.socket").write_text((build_dir / "systemd" / "parasightd@.socket").read_text())
    result = subprocess.run(["systemd-analyze", "security", "--offline=true", "parasightd@ci.service"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    if "--offline" in result.stderr and "unrecognized" in result.stderr:
        pytest.skip("this systemd-analyze cannot score unit files offline")
    match = re.search(r"Overall exposure level for parasightd@ci.service: ([0-9.]+)", result.stdout)
    assert match, result.stdout + result.stderr
    assert float(match.group(1)) <= 2.5, result.stdout


def test_the_service_is_hardened_and_socket_activated(build_dir):
    service = (build_dir / "systemd" / "parasightd@.service").read_text()
    for setting in ["Type=notify", "NoNewPrivileges=yes", "ProtectSystem=strict", "ProtectHome=yes", "PrivateTmp=yes",
                    "RestrictAddressFamilies=", "DeviceAllow=char-video4linux rw", "SupplementaryGroups=video",
                    "StateDirectory=", "RuntimeDirectory=", "WatchdogSec=", "--config /", "CapabilityBoundingSet=\n",
                    "SystemCallFilter=@system-service", "ProtectProc=invisible", "IPAddressDeny=any", "UMask=0027"]:
        assert setting in service, setting
    socket = (build_dir / "systemd" / "parasightd@.socket").read_text()
    assert "ListenStream=/run/parasight/%i.sock" in socket and "SocketMode=0660" in socket
    viewer = (build_dir / "systemd" / "parasightd-viewer@.socket").read_text()
    # The daemon knows the viewer's socket by this name (test_daemon.py activates one).
    assert "FileDescriptorName=http" in viewer and "Service=parasightd@%i.service" in viewer
