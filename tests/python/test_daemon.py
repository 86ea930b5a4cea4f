"""parasightd end to end on the synthetic camera, with `parasight subscribe` as the client: every
frame's pose while subscribed, track batches, stats; bad clients and bad configurations refused;
SIGTERM stops it cleanly."""
import json
import os
import pathlib
import signal
import socket
import stat
import subprocess
import sys
import time

from conftest import ROOT
from daemon_support import start


def wait_for(path, timeout=20):
    end = time.time() + timeout
    while time.time() < end:
        if os.path.exists(path):
            return
        time.sleep(0.02)
    raise AssertionError(f"{path} never appeared")


def test_subscribe_receives_every_pose_and_the_tracks(parasightd, parasight, tmp_path):
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", "synthetic:object?frames=120&rate=realtime&width=320&height=240",
                   "--listen", f"unix:{sock}", "--exit-when-done")
    try:
        wait_for(sock)
        sub = subprocess.run([str(parasight), "subscribe", "--socket", str(sock), "--streams", "poses,tracks,stats",
                              "--idle", "5"], capture_output=True, text=True, timeout=60)
        assert sub.returncode == 0, sub.stderr
        messages = [json.loads(line) for line in sub.stdout.splitlines()]
        poses = [int(m["frame_pose"].get("frame_id", 0)) for m in messages if "frame_pose" in m]
        tracks = [m["track_batch"] for m in messages if "track_batch" in m]
        assert poses and poses[-1] == 119
        assert poses == list(range(poses[0], 120)), "a pose for every frame while subscribed"
        assert len(poses) >= 60
        assert all(len(t.get("points", [])) >= 250 for t in tracks[1:])
        assert any("stats" in m for m in messages)
    finally:
        daemon.wait(timeout=30)
    assert daemon.returncode == 0
    assert not sock.exists()


def test_a_client_sending_garbage_is_dropped_alone(parasightd, parasight, tmp_path):
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", "synthetic:object?frames=0&rate=realtime&width=160&height=120",
                   "--listen", f"unix:{sock}")
    try:
        wait_for(sock)
        good = subprocess.Popen([str(parasight), "subscribe", "--socket", str(sock), "--streams", "poses",
                                 "--count", "40"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        bad = socket.socket(socket.AF_UNIX)
        bad.connect(str(sock))
        bad.sendall(b"\x05\xff\xff\xff\xff\xffnot protobuf at all")
        bad.settimeout(5)
        reply = bad.recv(4096)
        assert reply, "an error message before the disconnect"
        assert bad.recv(4096) == b"", "then the connection is closed"
        out, err = good.communicate(timeout=60)
        assert good.returncode == 0, err
        assert len(out.splitlines()) == 40
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
    assert daemon.returncode == 0, "SIGTERM stops cleanly"
    assert "refusing client" in daemon.stderr.read()


def test_configuration_is_validated_and_sets_the_socket_mode(parasightd, parasight, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("source: synthetic:object\nlisten: unix:/tmp/x.sock\nframerate: 30\n")
    result = subprocess.run([str(parasightd), "--config", str(bad)], capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "framerate" in result.stderr
    for body, named in [("refinement: {final_iterations: 0}\n", "refinement.final_iterations must be 1-1000"),
                        ("refinement: {local_block: 2}\n", "unknown refinement key 'local_block'"),
                        ("map: {min_track_survival: 1.5}\n", "map.min_track_survival"),
                        # in range for the key, but not a first block the mapper can factorize
                        ("map: {bootstrap_window: 2}\n", "bootstrap_window must be 0 (a full window) or at least 4 frames"),
                        ("tracker: 5\n", "tracker must be a mapping"),
                        # a wrong type names its key, what it wants and where (not "bad conversion")
                        ("tracker:\n  window: abc\n", "tracker.window must be an integer, not 'abc' (line 2"),
                        ("refine_calibration: perhaps\n", "refine_calibration must be true or false"),
                        # a key given twice is an error, not a silent pick of one of them
                        ("source: synthetic:object\nsource: synthetic:room\n", "'source' is given twice (line 2)"),
                        ("map:\n  window: 40\n  window: 20\n", "'map.window' is given twice"),
                        ("clients: {max_clients: 0}\n", "clients.max_clients must be 1-100000")]:
        bad.write_text(body)
        result = subprocess.run([str(parasightd), "--config", str(bad)], capture_output=True, text=True, timeout=30)
        assert result.returncode == 2 and named in result.stderr, (body, result.stderr)
    # The shipped example parses (its camera and paths overridden: there is no webcam here).
    example = ROOT / "systemd" / "example.yaml"
    result = subprocess.run([str(parasightd), "--config", str(example), "--source", "synthetic:object?frames=30&width=160&height=120",
                             "--listen", f"unix:{tmp_path / 'e.sock'}", "--session-dir", str(tmp_path / "s"), "--exit-when-done"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    sock = tmp_path / "m.sock"
    good = tmp_path / "good.yaml"
    good.write_text(f"source: synthetic:object?frames=0&rate=realtime&width=320&height=240\n"
                    f"listen: [unix:{sock}]\nunix_mode: '0600'\ntracker: {{window: 11, min_features: 100, max_features: 150}}\n")
    daemon = start(parasightd, "--config", good)
    try:
        wait_for(sock)
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
        sub = subprocess.run([str(parasight), "subscribe", "--socket", str(sock), "--streams", "tracks", "--count", "3"],
                             capture_output=True, text=True, timeout=60)
        assert sub.returncode == 0, sub.stderr
        points = [len(json.loads(line)["track_batch"].get("points", [])) for line in sub.stdout.splitlines()]
        assert all(100 <= n <= 150 for n in points)
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)


def test_tcp_needs_the_token(parasightd, parasight, tmp_path):
    port = 47000 + os.getpid() % 1000
    daemon = start(parasightd, "--source", "synthetic:object?frames=0&rate=realtime&width=160&height=120",
                   "--listen", f"tcp:127.0.0.1:{port}", "--token", "letmein")
    try:
        time.sleep(1.0)
        wrong = subprocess.run([str(parasight), "subscribe", "--tcp", f"127.0.0.1:{port}", "--token", "guess",
                                "--count", "1"], capture_output=True, text=True, timeout=30)
        assert wrong.returncode == 1 and "token" in wrong.stderr
        right = subprocess.run([str(parasight), "subscribe", "--tcp", f"127.0.0.1:{port}", "--token", "letmein",
                                "--streams", "poses", "--count", "2"], capture_output=True, text=True, timeout=30)
        assert right.returncode == 0, right.stderr
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
    no_token = subprocess.run([str(parasightd), "--listen", "tcp:127.0.0.1:0"], capture_output=True, text=True, timeout=30)
    assert no_token.returncode == 2 and "token" in no_token.stderr  # a configuration error


def test_sighup_replaces_the_tcp_token_refuses_a_bad_file_and_sets_the_next_session(parasightd, parasight, tmp_path):
    port = 48000 + os.getpid() % 1000
    config = tmp_path / "d.yaml"
    body = "source: synthetic:object?frames=0&rate=realtime&width=160&height=120\nlisten: tcp:127.0.0.1:{port}\ntoken: {token}\n"
    config.write_text(body.format(port=port, token="first"))
    daemon = start(parasightd, "--config", config)

    def connects(token):
        r = subprocess.run([str(parasight), "subscribe", "--tcp", f"127.0.0.1:{port}", "--token", token, "--streams", "poses",
                            "--count", "1"], capture_output=True, text=True, timeout=30)
        return r.returncode == 0

    try:
        end = time.time() + 20
        while not connects("first") and time.time() < end:
            time.sleep(0.2)
        assert connects("first")
        config.write_text(body.format(port=port, token="second"))
        daemon.send_signal(signal.SIGHUP)
        time.sleep(0.5)
        assert not connects("first"), "the old token no longer works"
        assert connects("second")
        config.write_text("source: [not, a, string\n")
        daemon.send_signal(signal.SIGHUP)
        time.sleep(0.5)
        assert connects("second"), "a bad file changes nothing"

        def track_counts():
            r = subprocess.run([str(parasight), "subscribe", "--tcp", f"127.0.0.1:{port}", "--token", "second", "--streams",
                                "tracks", "--count", "3"], capture_output=True, text=True, timeout=30)
            assert r.returncode == 0, r.stderr
            return [len(json.loads(line)["track_batch"].get("points", [])) for line in r.stdout.splitlines()]

        assert max(track_counts()) > 60
        # Tracker settings apply from the next session: a reset starts one.
        config.write_text(body.format(port=port, token="second") + "tracker: {min_features: 40, max_features: 60}\n")
        daemon.send_signal(signal.SIGHUP)
        time.sleep(0.5)
        reset = subprocess.run([str(parasight), "session", "reset", "--wait", "--tcp", f"127.0.0.1:{port}", "--token", "second"],
                               capture_output=True, text=True, timeout=120)
        assert reset.returncode == 0, reset.stderr
        assert max(track_counts()) <= 60
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=60)
    assert daemon.returncode == 0
    assert "token replaced" in err and "configuration refused" in err


def rss_mb(pid):
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def test_memory_held_for_slow_subscribers_is_returned_when_they_leave(parasightd, tmp_path):
    """200 subscribers to every stream that never read fill their buffers (up to 4 MiB each); once
    they disconnect the daemon's RSS comes back to within 20 % of what it was before them."""
    sys.path.insert(0, str(ROOT / "clients" / "python"))
    from parasight_client import parasight_pb2
    from parasight_client.client import write_delimited
    sock = tmp_path / "m.sock"
    # --no-map: the daemon's own memory then stays flat (a growing map would blur the figure).
    daemon = start(parasightd, "--listen", f"unix:{sock}", "--no-map", "--source",
                   "synthetic:object?frames=0&rate=realtime&width=320&height=240")
    try:
        wait_for(sock)
        time.sleep(2)
        before = rss_mb(daemon.pid)
        clients = []
        for _ in range(200):
            s = socket.socket(socket.AF_UNIX)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.connect(str(sock))
            hello = parasight_pb2.Envelope()
            hello.hello.version.major = 1
            hello.hello.client_name = "slow"
            write_delimited(s, hello)
            subscribe = parasight_pb2.Envelope()
            subscribe.subscribe.streams.extend([1, 2, 3, 4, 5])
            write_delimited(s, subscribe)
            clients.append(s)
        time.sleep(6)
        during = rss_mb(daemon.pid)
        for s in clients:
            s.close()
        time.sleep(2)
        after = rss_mb(daemon.pid)
        assert during > before + 20, f"the slow subscribers did not cost memory ({before:.0f} -> {during:.0f} MB)"
        assert after <= 1.2 * before, f"RSS {before:.0f} MB before, {during:.0f} with them, {after:.0f} after"
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=60)


def test_solve_view_moves_a_virtual_camera_through_the_lens(parasightd, tmp_path):
    """The viewer's camera control over the protocol: a map point dragged 40 px to the right ends
    within 0.05 px of its goal; a goal behind the camera is an INVALID_ARGUMENT error."""
    sys.path.insert(0, str(ROOT / "clients" / "python"))
    from parasight_client import parasight_pb2
    from parasight_client.client import Client
    sock = tmp_path / "v.sock"
    daemon = start(parasightd, "--listen", f"unix:{sock}", "--no-start")
    try:
        wait_for(sock)
        client = Client.connect_unix(sock)
        envelope = parasight_pb2.Envelope()
        request = envelope.control_request
        request.request_id = 7
        view = request.solve_view
        view.start.rotation.w = 1
        view.intrinsics.width, view.intrinsics.height = 1280, 720
        view.intrinsics.fx = view.intrinsics.fy = 900
        view.intrinsics.cx, view.intrinsics.cy = 640, 360
        goal = view.goals.add()
        goal.point.x, goal.point.y, goal.point.z = 0.5, 0.2, 3.0
        goal.x, goal.y = 640 + 900 * 0.5 / 3 + 40, 360 + 900 * 0.2 / 3
        client.send(envelope)
        reply = next(m for m in client.messages(timeout=10) if m.HasField("control_reply") or m.HasField("error"))
        assert reply.HasField("control_reply"), reply
        solved = reply.control_reply.solved_view
        assert reply.control_reply.request_id == 7
        assert solved.reached and solved.under_constrained and solved.max_error_px <= 0.05, solved
        goal.point.z = -3.0
        request.request_id = 8
        client.send(envelope)
        error = next(m for m in client.messages(timeout=10) if m.HasField("control_reply") or m.HasField("error"))
        assert error.HasField("error") and error.error.code == parasight_pb2.ERROR_INVALID_ARGUMENT, error
        assert error.error.request_id == 8
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=60)


def test_socket_activation_serves_the_protocol_and_the_viewer_on_the_sockets_systemd_passes(parasightd, parasight, tmp_path):
    """What systemd does for parasightd@.socket with a second ListenStream named `http`
    (FileDescriptorName=http): the listening sockets arrive as fds 3 and 4 with LISTEN_FDS,
    LISTEN_PID and LISTEN_FDNAMES, and no --listen is given. The unix socket speaks the protocol,
    the one named http serves the viewer's page and its WebSocket."""
    control = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    control.bind(str(tmp_path / "activated.sock"))
    control.listen(8)
    http = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    http.bind(("127.0.0.1", 0))
    http.listen(8)
    port = http.getsockname()[1]

    def as_systemd_passes_them():
        os.dup2(control.fileno(), 3)
        os.dup2(http.fileno(), 4)

    env = dict(os.environ, LISTEN_FDS="2", LISTEN_FDNAMES="control:http")
    # LISTEN_PID must be the daemon's own pid: the shell sets it to its own and then becomes the daemon.
    daemon = subprocess.Popen(["/bin/sh", "-c", 'LISTEN_PID=$$ exec "$0" "$@"', str(parasightd),
                               "--source", "synthetic:object?frames=0&rate=realtime&width=160&height=120", "--no-map"],
                              env=env, preexec_fn=as_systemd_passes_them, close_fds=False,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    control.close()
    http.close()
    try:
        sub = subprocess.run([str(parasight), "subscribe", "--socket", str(tmp_path / "activated.sock"), "--streams", "poses",
                              "--count", "2"], capture_output=True, text=True, timeout=60)
        assert sub.returncode == 0, sub.stderr
        assert len([line for line in sub.stdout.splitlines() if "frame_pose" in line]) == 2, sub.stdout

        def exchange(request):
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                s.sendall(request.encode())
                reply = b""
                while b"\r\n\r\n" not in reply:
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    reply += chunk
                return reply.decode("latin-1")

        page = exchange("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        assert page.startswith("HTTP/1.1 200"), page[:200]
        upgrade = exchange("GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: parasight.v1\r\n\r\n")
        assert upgrade.startswith("HTTP/1.1 101"), upgrade[:200]
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, stderr = daemon.communicate(timeout=30)
    assert daemon.returncode == 0, stderr
    assert "systemd fd 3" in stderr and "systemd fd 4" in stderr, stderr


# Every numeric key of the configuration file with a value just outside its range at each end, and
# the words the error must contain (the key, as the file spells it).
OUT_OF_RANGE = {
    "clients.max_clients": [(0, "clients.max_clients must be 1-100000"), (100001, "clients.max_clients must be 1-100000")],
    "clients.handshake_timeout_s": [(0, "clients.handshake_timeout_s must be in (0, 3600]"), (3601, "clients.handshake_timeout_s")],
    "tracker.window": [(3, "tracker.window must be 5-31, not 3"), (33, "tracker.window must be 5-31"), (12, "tracker.window must be odd")],
    "tracker.levels": [(0, "tracker.levels must be 1-8, not 0"), (9, "tracker.levels must be 1-8, not 9")],
    "tracker.min_features": [(0, "tracker.min_features must be 1-100000"), (100001, "tracker.min_features")],
    "tracker.max_features": [(0, "tracker.max_features must be 1-100000"), (100001, "tracker.max_features")],
    "map.window": [(3, "map.window must be 4-200 keyframes (0: the default), not 3"), (201, "map.window must be 4-200")],
    "map.overlap": [(-1, "map.overlap must be at least 1 and smaller than map.window"), (40, "map.overlap")],
    "map.keyframe_interval": [(-1, "map.keyframe_interval must be 0-30, not -1"), (31, "map.keyframe_interval must be 0-30, not 31")],
    "map.min_track_survival": [(-0.1, "map.min_track_survival must be 0-1, not -0.1"), (1.5, "map.min_track_survival must be 0-1, not 1.5")],
    "map.bootstrap_window": [(-1, "map.bootstrap_window must be 0-1000"), (1001, "map.bootstrap_window must be 0-1000")],
    "refinement.block_iterations": [(0, "refinement.block_iterations must be 1-1000"), (1001, "refinement.block_iterations")],
    "refinement.local_blocks": [(0, "refinement.local_blocks must be 1-100"), (101, "refinement.local_blocks must be 1-100")],
    "refinement.local_iterations": [(0, "refinement.local_iterations must be 1-1000"), (1001, "refinement.local_iterations")],
    "refinement.final_iterations": [(0, "refinement.final_iterations must be 1-1000"), (1001, "refinement.final_iterations")],
    "refinement.release_focal_after_blocks": [(-1, "refinement.release_focal_after_blocks must be 0-1000"),
                                              (1001, "refinement.release_focal_after_blocks")],
}
# The keys that take no number: a switch, a path, a URI or a text, each refused for a wrong type.
NOT_NUMERIC = {"source", "listen", "token", "token_file", "unix_mode", "group", "session_dir", "calibration", "refine_calibration",
               "scale_calibration", "start_session", "web_root", "map.enabled", "tracker.align_to_reference"}


def known_keys(parasightd, tmp_path):
    """Every key the configuration reader knows, from its own 'unknown key' errors."""
    keys = set()
    bad = tmp_path / "probe.yaml"
    for section in [None, "clients", "tracker", "map", "refinement"]:
        bad.write_text("nosuch: 1\n" if section is None else f"{section}: {{nosuch: 1}}\n")
        err = subprocess.run([str(parasightd), "--config", str(bad)], capture_output=True, text=True, timeout=30).stderr
        known = err.split("(known: ")[1].split(")")[0].split(", ")
        keys |= {k if section is None else f"{section}.{k}" for k in known}
    return keys - {"clients", "tracker", "map", "refinement"}


def test_every_numeric_configuration_key_out_of_range_is_refused_by_its_name(parasightd, tmp_path):
    keys = known_keys(parasightd, tmp_path)
    assert keys == set(OUT_OF_RANGE) | NOT_NUMERIC, f"keys without a case here: {keys - set(OUT_OF_RANGE) - NOT_NUMERIC}"
    bad = tmp_path / "bad.yaml"
    for key, cases in OUT_OF_RANGE.items():
        section, name = key.split(".")
        for value, named in cases:
            bad.write_text(f"{section}:\n  {name}: {value}\n")
            result = subprocess.run([str(parasightd), "--config", str(bad)], capture_output=True, text=True, timeout=30)
            assert result.returncode == 2 and named in result.stderr, (key, value, result.stderr)
