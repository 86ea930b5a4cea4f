"""parasightd live in Foxglove: the bridge (parasight_client.foxglove_bridge) serves a running daemon's
poses, map, preview and tracks on the Foxglove WebSocket protocol; a client speaking that published
protocol (here with `websockets`, not Foxglove's own code) subscribes to every channel, receives each,
and decodes them with the schemas the bridge advertised."""
import asyncio
import base64
import json
import os
import re
import signal
import struct
import subprocess
import sys

import pytest

from daemon_support import start, wait_until

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


async def watch(port, seconds):
    import websockets
    channels, counts, newest = {}, {}, {}  # newest: the last payload of each topic
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        loop = asyncio.get_event_loop()
        end = loop.time() + seconds
        while loop.time() < end:
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=1)
            except asyncio.TimeoutError:
                continue
            if isinstance(message, str):
                j = json.loads(message)
                if j["op"] == "advertise":
                    fresh = [c for c in j["channels"] if c["id"] not in channels]
                    channels.update({c["id"]: c for c in j["channels"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in fresh]}))
            elif message[0] == 1:  # message data: opcode, subscription id, timestamp, payload
                subscription, _ = struct.unpack_from("<IQ", message, 1)
                topic = channels[subscription]["topic"]
                counts[topic] = counts.get(topic, 0) + 1
                newest[topic] = message[13:]  # the newest
    return channels, counts, newest


def decode(channel, payload):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"])).FromString(payload)


def test_foxglove_sees_the_camera_the_map_and_the_features_of_a_running_daemon(parasightd, tmp_path):
    pytest.importorskip("foxglove", reason="foxglove-sdk is in scripts/requirements.txt: run scripts/dev venv")
    pytest.importorskip("websockets", reason="websockets is in scripts/requirements.txt")
    sock = tmp_path / "d.sock"
    daemon = start(parasightd, "--source", "synthetic:room?width=320&height=240&frames=0&rate=realtime", "--listen", f"unix:{sock}")
    bridge = None
    try:
        wait_until(sock.exists, 20, "the socket appears")
        env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "clients", "python"))
        bridge = subprocess.Popen([sys.executable, "-m", "parasight_client.foxglove_bridge", "--socket", str(sock), "--port", "0"],
                                  stderr=subprocess.PIPE, text=True, env=env)
        line = bridge.stderr.readline()
        port = int(re.search(r"ws://127\.0\.0\.1:(\d+)", line).group(1))
        channels, counts, newest = asyncio.run(watch(port, 8))
    finally:
        if bridge is not None:
            bridge.terminate()
            bridge.wait(timeout=30)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=120)
    by_topic = {c["topic"]: c for c in channels.values()}
    assert {t: by_topic[t]["schemaName"] for t in by_topic} == {
        "/tf": "foxglove.FrameTransform", "/camera/pose": "foxglove.PoseInFrame", "/map/points": "foxglove.PointCloud",
        "/map/cameras": "foxglove.PosesInFrame", "/camera/image/compressed": "foxglove.CompressedImage",
        "/camera/features": "foxglove.PointCloud"}
    for topic in by_topic:
        assert counts.get(topic, 0) > 0, f"nothing on {topic}: {counts}"
    assert counts["/tf"] > 20  # poses at the camera's rate
    tf = decode(by_topic["/tf"], newest["/tf"])
    assert tf.parent_frame_id == "map" and tf.child_frame_id == "camera"
    cloud = decode(by_topic["/map/points"], newest["/map/points"])  # the map after several blocks
    assert [f.name for f in cloud.fields] == ["x", "y", "z"] and len(cloud.data) == 12 * (len(cloud.data) // 12) > 0
    image = decode(by_topic["/camera/image/compressed"], newest["/camera/image/compressed"])
    assert image.format == "jpeg" and image.data[:2] == b"\xff\xd8"


def test_the_bridge_refuses_to_serve_beyond_this_machine_unless_told_to(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "clients", "python"))
    result = subprocess.run([sys.executable, "-m", "parasight_client.foxglove_bridge", "--socket", str(tmp_path / "none"),
                             "--host", "0.0.0.0"], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 2 and "--allow-remote" in result.stderr
