"""parasightd's map: streamed as it grows, persisted per block in the session directory (readable
after kill -9), finished on SIGTERM, exported on request."""
import json
import signal
import subprocess
import sys

from conftest import ROOT

sys.path.insert(0, str(ROOT / "clients" / "python"))
from parasight_client import parasight_pb2  # noqa: E402  (the committed generated module)

from daemon_support import start, wait_until  # noqa: E402

ROOM = "synthetic:room?width=320&height=240"


def session_of(root):
    sessions = [p for p in root.iterdir() if p.is_dir()] if root.exists() else []
    return sessions[0] if len(sessions) == 1 else None


def session_version(root):
    session = session_of(root)
    if session is None or not (session / "session.json").exists():
        return 0
    return json.loads((session / "session.json").read_text())["map_version"]


def map_version(root):
    session = session_of(root)
    if session is None or not (session / "map.pb").exists():
        return 0
    return read_map(session).version


def read_map(session):
    snapshot = parasight_pb2.MapSnapshot()
    snapshot.ParseFromString((session / "map.pb").read_bytes())
    return snapshot


def test_subscribers_get_every_pose_and_the_map_as_it_grows(parasightd, parasight, tmp_path):
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=150&rate=realtime", "--listen", f"unix:{sock}", "--exit-when-done")
    try:
        wait_until(sock.exists, 20, "the socket appears")
        sub = subprocess.run([str(parasight), "subscribe", "--socket", str(sock), "--streams", "poses,map", "--idle", "8"],
                             capture_output=True, text=True, timeout=120)
        assert sub.returncode == 0, sub.stderr
    finally:
        _, daemon_log = daemon.communicate(timeout=60)
    assert daemon.returncode == 0
    messages = [json.loads(line) for line in sub.stdout.splitlines()]
    poses = [m["frame_pose"] for m in messages if "frame_pose" in m]
    frames = [int(p.get("frame_id", 0)) for p in poses]
    missing = sorted(set(range(frames[0], 150)) - set(frames)) if frames else "all"
    assert frames and frames == list(range(frames[0], 150)), f"a pose for every frame while subscribed; missing {missing}\n{daemon_log}"
    deltas = [m["map_delta"] for m in messages if "map_delta" in m]
    assert len(deltas) >= 3, "the map arrives block by block"
    version = 0
    points = set()
    for d in deltas:
        assert int(d.get("base_version", 0)) == version, "each delta applies to the version before it"
        version = int(d["version"])
        points |= {int(p.get("point_id", 0)) for p in d.get("points_added", [])}
        points -= {int(i) for i in d.get("points_removed", [])}
    assert len(points) > 200
    statuses = [p["status"] for p in poses]
    assert statuses[0] == "POSE_INITIALISING"
    first_map = next(i for i, m in enumerate(messages) if "map_delta" in m)
    after = [m["frame_pose"]["status"] for m in messages[first_map:] if "frame_pose" in m]
    assert after.count("POSE_TRACKING") >= 0.8 * len(after), "once a map exists the live pose tracks"


def test_kill_9_leaves_a_complete_map_of_the_last_finished_block(parasightd, parasight, tmp_path):
    sessions = tmp_path / "sessions"
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=0&rate=realtime", "--listen", f"unix:{sock}",
                   "--session-dir", sessions)
    try:
        wait_until(lambda: map_version(sessions) >= 3, 90, "three map versions are written")
    finally:
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(timeout=30)
    session = session_of(sessions)
    state = json.loads((session / "session.json").read_text())
    snapshot = read_map(session)
    # Each version's session.json is replaced just before its map.pb: a kill between the two leaves
    # session.json one version ahead, never behind.
    assert state["map_version"] >= snapshot.version >= 3, "map.pb is written last: never newer than session.json"
    assert len(snapshot.cameras) > 10 and len(snapshot.points) > 100
    out = tmp_path / "export"
    exported = subprocess.run([str(parasight), "export", "--session", str(session), "--out", str(out)],
                              capture_output=True, text=True, timeout=60)
    assert exported.returncode == 0, exported.stderr
    ply = (out / "points.ply").read_text()
    assert f"element vertex {len(snapshot.points)}" in ply
    assert len((out / "poses.tum").read_text().splitlines()) >= len(snapshot.cameras)
    assert not list(session.glob("*.tmp*")) and not list(session.glob(".*")), "no half-written files left behind"


def test_sigterm_writes_the_final_map_and_exits_0(parasightd, tmp_path):
    sessions = tmp_path / "sessions"
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=0&rate=realtime", "--listen", f"unix:{sock}",
                   "--session-dir", sessions)
    wait_until(lambda: session_version(sessions) >= 1, 90, "a first map is written")
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=120)
    assert daemon.returncode == 0, err
    state = json.loads((session_of(sessions) / "session.json").read_text())
    assert state["final"] is True
    assert read_map(session_of(sessions)).version == state["map_version"]
    assert "solving the final map" in err


def test_export_over_the_socket_answers_with_the_current_map(parasightd, parasight, tmp_path):
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", f"{ROOM}&frames=0&rate=realtime", "--listen", f"unix:{sock}")
    try:
        wait_until(sock.exists, 20, "the socket appears")
        early = subprocess.run([str(parasight), "export", "--socket", str(sock), "--out", str(tmp_path / "early")],
                               capture_output=True, text=True, timeout=60)
        assert early.returncode == 1 and "empty" in early.stderr, "before the first block there is nothing to export"
        out = tmp_path / "out"

        def exported():
            r = subprocess.run([str(parasight), "export", "--socket", str(sock), "--format", "all", "--out", str(out)],
                               capture_output=True, text=True, timeout=60)
            return r.returncode == 0

        wait_until(exported, 90, "an export succeeds")
        for name in ["points.ply", "poses.tum", "colmap/cameras.txt", "colmap/images.txt", "colmap/points3D.txt", "map.mcap"]:
            assert (out / name).stat().st_size > 0, name
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=120)
    assert daemon.returncode == 0


def test_export_of_a_truncated_map_says_it_is_damaged_not_empty(parasightd, parasight, tmp_path):
    """map.pb cut to its first 1000 bytes either still parses as a (smaller) MapSnapshot, which export
    finds short of session.json's counts for the same version, or does not parse at all: either way
    export refuses it as truncated or damaged (exit 1), not as an empty session."""
    sessions = tmp_path / "sessions"
    result = subprocess.run([str(parasightd), "--source", "synthetic:object?frames=30&width=160&height=120",
                             "--listen", f"unix:{tmp_path / 'd.sock'}", "--session-dir", str(sessions), "--exit-when-done"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    session = session_of(sessions)
    whole = subprocess.run([str(parasight), "export", "--session", str(session), "--out", str(tmp_path / "whole")],
                           capture_output=True, text=True, timeout=60)
    assert whole.returncode == 0, whole.stderr
    data = (session / "map.pb").read_bytes()
    assert len(data) > 1000
    (session / "map.pb").write_bytes(data[:1000])
    cut = subprocess.run([str(parasight), "export", "--session", str(session), "--out", str(tmp_path / "cut")],
                         capture_output=True, text=True, timeout=60)
    assert cut.returncode == 1 and "truncated or damaged" in cut.stderr, cut.stderr
    assert "no block has been solved" not in cut.stderr
