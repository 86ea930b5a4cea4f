"""`parasight sources`, `info` and `record` on this machine (no cameras): they work, say what they
found, and a recording killed mid-write still replays up to its last whole frame."""
import os
import re
import signal
import subprocess
import time

from test_cli import run


def test_sources_works_without_cameras_and_says_so(parasight):
    result = run(parasight, "sources")
    assert result.returncode == 0, result.stderr
    assert "V4L2" in result.stdout and "libcamera" in result.stdout
    if not os.path.exists("/dev/video0"):
        assert "No cameras found" in result.stdout
    assert "WARN" not in result.stderr and "INFO" not in result.stderr  # libcamera's log is quiet


def test_info_names_a_missing_camera_plainly(parasight):
    result = run(parasight, "info", "v4l2:/dev/v4l/by-id/usb-No_Such_Camera-video-index0")
    assert result.returncode == 1
    assert "does not exist" in result.stderr and "plugged in" in result.stderr


def test_record_then_info_then_replay_round_trips(parasight, tmp_path):
    out = tmp_path / "room.psrec"
    result = run(parasight, "record", "synthetic:room?width=160&height=120", "--out", out, "--count", "12")
    assert result.returncode == 0, result.stderr
    assert re.search(r"recorded 12 frames", result.stdout)
    info = run(parasight, "info", f"replay:{out}")
    assert info.returncode == 0, info.stderr
    assert re.search(r"frames:\s+12", info.stdout)
    assert "GREY 160x120" in info.stdout
    again = tmp_path / "again.psrec"
    assert run(parasight, "record", f"replay:{out}", "--out", again).returncode == 0
    # Same frames, same timestamps: only the header's uri and creation time differ.
    a, b = out.read_bytes(), again.read_bytes()
    assert a[a.index(b"PSFR"):] == b[b.index(b"PSFR"):]


def test_hotel_folder_info_counts_fifty_one_frames(parasight, shared_data):
    info = run(parasight, "info", f"replay:{shared_data / 'hotel'}")
    assert info.returncode == 0, info.stderr
    assert re.search(r"frames:\s+51", info.stdout)
    assert "512x480" in info.stdout


def test_a_recorder_killed_mid_write_leaves_a_replayable_file(parasight, tmp_path):
    out = tmp_path / "killed.psrec"
    proc = subprocess.Popen([str(parasight), "record", "synthetic:object?frames=0&rate=realtime", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and (not out.exists() or out.stat().st_size < 2_000_000):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert out.stat().st_size >= 2_000_000
    info = run(parasight, "info", f"replay:{out}")
    assert info.returncode == 0, info.stderr
    frames = int(re.search(r"frames:\s+(\d+)", info.stdout).group(1))
    assert frames >= 6  # 640x480 GREY frames are 307 kB each


def test_sigterm_stops_a_recording_cleanly(parasight, tmp_path):
    out = tmp_path / "stopped.psrec"
    proc = subprocess.Popen([str(parasight), "record", "synthetic:object?frames=0&rate=realtime&width=160&height=120",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0
    recorded = int(re.search(r"recorded (\d+) frames", stdout).group(1))
    info = run(parasight, "info", f"replay:{out}")
    assert re.search(rf"frames:\s+{recorded}\b", info.stdout)
