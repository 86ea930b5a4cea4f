"""parasightd's sessions under control requests: list sources, stop (final map), start on another
source, refuse a bad one, reset (dropped map, fresh session, subscribers resynchronised), and a daemon
started without a session."""
import json
import signal
import subprocess
import threading
import time

from daemon_support import start, wait_until

ROOM = "synthetic:room?width=320&height=240"


def session(parasight, sock, *args, timeout=180):
    return subprocess.run([str(parasight), "session", *args, "--socket", str(sock)], capture_output=True, text=True,
                          timeout=timeout)


def only_session(root):
    wait_until(lambda: root.exists() and len(list(root.iterdir())) == 1, 30, "the session directory appears")
    return next(root.iterdir())


def state(directory):
    path = directory / "session.json"
    return json.loads(path.read_text()) if path.exists() else None


def test_sources_stop_start_and_a_refused_source(parasightd, parasight, tmp_path):
    sock, root = tmp_path / "d.sock", tmp_path / "sessions"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=0&rate=realtime", "--listen", f"unix:{sock}", "--session-dir", root)
    try:
        wait_until(sock.exists, 20, "the socket appears")
        listed = session(parasight, sock, "sources")
        assert listed.returncode == 0, listed.stderr
        uris = [line.split()[0] for line in listed.stdout.splitlines()]
        assert {"synthetic:object", "synthetic:room", "synthetic:terrain"} <= set(uris)

        busy = session(parasight, sock, "start", "synthetic:terrain")
        assert busy.returncode == 1 and "is running" in busy.stderr, "one session at a time"

        first = only_session(root)
        wait_until(lambda: (state(first) or {}).get("map_version", 0) >= 1, 90, "a first map")
        stopped = session(parasight, sock, "stop", "--wait")
        assert stopped.returncode == 0, stopped.stderr
        assert first.name in stopped.stdout and "stopped" in stopped.stdout
        assert state(first)["final"] is True, "stop_session writes the final map"

        bad = session(parasight, sock, "start", "nosuchbackend:thing")
        assert bad.returncode != 0 and "nosuchbackend" in bad.stderr, bad.stderr
        missing = session(parasight, sock, "start", "v4l2:/dev/video99")
        assert missing.returncode == 1 and "/dev/video99" in missing.stderr, missing.stderr
        assert len(list(root.iterdir())) == 1, "a source that did not open leaves no session directory"

        started = session(parasight, sock, "start", "synthetic:terrain?width=320&height=240&frames=0&rate=realtime")
        assert started.returncode == 0, started.stderr
        assert "running on synthetic:terrain" in started.stdout
        second = [p for p in root.iterdir() if p != first]
        assert len(second) == 1
        wait_until(lambda: state(second[0]) is not None, 90, "the new session writes its map")
        assert state(second[0])["source"].startswith("synthetic:terrain")
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=120)
    assert daemon.returncode == 0, err
    assert state(second[0])["final"] is True, "SIGTERM finishes the running session"


def test_reset_drops_the_map_and_subscribers_follow_the_new_session(parasightd, parasight, tmp_path):
    sock, root = tmp_path / "d.sock", tmp_path / "sessions"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=0&rate=realtime", "--listen", f"unix:{sock}", "--session-dir", root)
    try:
        wait_until(sock.exists, 20, "the socket appears")
        sub = subprocess.Popen([str(parasight), "subscribe", "--socket", str(sock), "--streams", "map,events", "--idle", "10"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines = []
        reader = threading.Thread(target=lambda: lines.extend(sub.stdout))
        reader.start()
        first = only_session(root)
        wait_until(lambda: (state(first) or {}).get("map_version", 0) >= 2, 90, "two map versions")
        reset = session(parasight, sock, "reset", "--wait")
        assert reset.returncode == 0, reset.stderr
        new_id = reset.stdout.split()[1]
        assert new_id != first.name
        new_dir = root / new_id
        wait_until(lambda: (state(new_dir) or {}).get("map_version", 0) >= 2, 90, "the new session's map grows")
        assert state(first)["final"] is False, "a reset drops the old map instead of finishing it"
        session(parasight, sock, "stop", "--wait")
        sub.wait(timeout=60)
        reader.join()
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.communicate(timeout=120)
    messages = [json.loads(line) for line in lines]
    started = [i for i, m in enumerate(messages) if m.get("event", {}).get("session_started") == new_id]
    assert started, "a session_started event names the new session"
    # From the new session's start on, the map stream is self-consistent: a snapshot, then deltas
    # that each apply to the version before them.
    after = [m for m in messages[started[0]:] if "map_snapshot" in m or "map_delta" in m]
    assert after and "map_snapshot" in after[0], "the new map starts with a snapshot"
    version = int(after[0]["map_snapshot"].get("version", 0))
    deltas = 0
    for m in after[1:]:
        if "map_snapshot" in m:
            version = int(m["map_snapshot"].get("version", 0))
            continue
        assert int(m["map_delta"].get("base_version", 0)) == version
        version = int(m["map_delta"]["version"])
        deltas += 1
    assert deltas >= 2


def test_a_daemon_started_with_no_start_waits_for_start_session(parasightd, parasight, tmp_path):
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=40", "--listen", f"unix:{sock}", "--no-start", "--exit-when-done")
    wait_until(sock.exists, 20, "the socket appears")
    time.sleep(1)
    assert daemon.poll() is None, "without a session --exit-when-done has nothing to finish"
    stopped = session(parasight, sock, "stop")
    assert stopped.returncode == 0 and "(none)" in stopped.stdout
    started = session(parasight, sock, "start")
    assert started.returncode == 0 and "running on synthetic:room" in started.stdout, started.stderr
    _, err = daemon.communicate(timeout=120)
    assert daemon.returncode == 0, err
    assert "stopped after 40 frames" in err
