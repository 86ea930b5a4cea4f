"""Keyframed virtual-camera paths end to end: parasightd answers build_camera_path with a frame for
every frame that passes through the keyframes, and `parasight render-path` renders a session's map
along a path JSON (as the viewer exports it) into images and poses.tum."""
import json
import math
import signal
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from daemon_support import start, wait_until


def look_at(centre, target):
    """cam_from_world (CV frame: x right, y down, z forward) of a camera at `centre` looking at `target`."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross([0, 1, 0], forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    r = np.stack([right, down, forward])  # rows: cam_from_world rotation
    t = -r @ centre
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    q = {"w": w, "x": (r[2, 1] - r[1, 2]) / (4 * w), "y": (r[0, 2] - r[2, 0]) / (4 * w), "z": (r[1, 0] - r[0, 1]) / (4 * w)}
    return {"rotation": q, "translation": {"x": t[0], "y": t[1], "z": t[2]}}


def path_message(centre_of_map, radius):
    c = np.asarray(centre_of_map)
    keyframes = []
    for frame, angle in [(0, -0.3), (20, 0.0), (45, 0.35)]:
        eye = c + radius * np.array([math.sin(angle), -0.3, -math.cos(angle)])
        keyframes.append({"frame": frame, "camFromWorld": look_at(eye, c), "fx": 500})
    return {"intrinsics": {"width": 320, "height": 240, "fx": 500, "fy": 500, "cx": 160, "cy": 120},
            "keyframes": keyframes,
            "controlPoints": [{"x": c[0], "y": c[1], "z": c[2]}],
            "framesPerSecond": 30}


@pytest.fixture(scope="module")
def session(parasightd, tmp_path_factory):
    """A session directory with the final map of 150 synthetic frames."""
    out = tmp_path_factory.mktemp("sessions")
    sock = out / "d.sock"
    daemon = start(parasightd, "--listen", f"unix:{sock}", "--session-dir", out, "--exit-when-done",
                   "--source", "synthetic:object?frames=150")
    _, err = daemon.communicate(timeout=180)
    assert daemon.returncode == 0, err
    dirs = [d for d in out.iterdir() if (d / "map.pb").exists()]
    assert dirs, err
    return dirs[0]


def map_centre(session):
    points = [[float(v) for v in line.split()[:3]] for line in (session / "points.ply").read_text().splitlines()
              if line and line[0] in "-0123456789"]
    pts = np.array(points)
    centre = np.median(pts, axis=0)
    return centre, float(np.percentile(np.linalg.norm(pts - centre, axis=1), 90))


def test_render_path_renders_the_map_along_the_keyframed_path(parasight, session, tmp_path):
    centre, extent = map_centre(session)
    path_file = tmp_path / "path.json"
    path_file.write_text(json.dumps(path_message(centre, 3 * extent)))
    out = tmp_path / "frames"
    video = tmp_path / "path.avi"
    result = subprocess.run([str(parasight), "render-path", "--path", str(path_file), "--session", str(session), "--out", str(out),
                             "--video", str(video)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    images = sorted(out.glob("frame_*.png"))
    assert len(images) == 46, [p.name for p in images][:5]
    # A Motion-JPEG AVI: a RIFF AVI header and one JPEG (start-of-image marker) per frame.
    data = video.read_bytes()
    assert data[:4] == b"RIFF" and data[8:12] == b"AVI ", data[:16]
    assert data.count(b"\xff\xd8\xff") == 46
    poses = [line for line in (out / "poses.tum").read_text().splitlines() if line and not line.startswith("#")]
    assert len(poses) == 46
    # Something of the map is in every frame (the path looks at its centre).
    from PIL import Image
    for image in (images[0], images[23], images[-1]):
        pixels = np.asarray(Image.open(image).convert("RGB")).astype(int)
        background = pixels[0, 0]
        assert (np.abs(pixels - background).sum(axis=2) > 30).sum() > 200, image.name


def test_render_path_refuses_a_file_that_is_not_a_path(parasight, session, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"keyframes": "no"}')
    result = subprocess.run([str(parasight), "render-path", "--path", str(bad), "--session", str(session), "--out", str(tmp_path / "o")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "not a camera path" in result.stderr


def test_the_daemon_builds_a_path_through_every_keyframe(parasightd, tmp_path):
    sys.path.insert(0, str(ROOT / "clients" / "python"))
    from google.protobuf import json_format
    from parasight_client import parasight_pb2
    from parasight_client.client import Client
    sock = tmp_path / "p.sock"
    daemon = start(parasightd, "--listen", f"unix:{sock}", "--no-start")
    try:
        wait_until(sock.exists, 20, "the socket")
        client = Client.connect_unix(sock)
        envelope = parasight_pb2.Envelope()
        envelope.control_request.request_id = 3
        json_format.ParseDict(path_message([0, 0, 0], 5.0), envelope.control_request.build_camera_path.path)
        client.send(envelope)
        reply = next(m for m in client.messages(timeout=20) if m.HasField("control_reply") or m.HasField("error"))
        assert reply.HasField("control_reply"), reply
        path = reply.control_reply.camera_path
        assert len(path.frames) == 46
        for keyframe in path.keyframes:
            frame = path.frames[keyframe.frame]
            # Exact up to the normalization of the keyframe's quaternion (1e-16).
            a, b = frame.cam_from_world, keyframe.cam_from_world
            for x, y in [(a.rotation.w, b.rotation.w), (a.rotation.x, b.rotation.x), (a.rotation.y, b.rotation.y),
                         (a.rotation.z, b.rotation.z), (a.translation.x, b.translation.x),
                         (a.translation.y, b.translation.y), (a.translation.z, b.translation.z)]:
                assert abs(x - y) < 1e-12, (keyframe.frame, a, b)
        assert path.max_trace_error_px < 1.0
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=60)
