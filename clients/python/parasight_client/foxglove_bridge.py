"""parasightd live in Foxglove: a bridge that subscribes to a running daemon over its socket protocol and
serves what it streams on the Foxglove WebSocket protocol (the `foxglove-sdk` package's server), so
Foxglove (app or web, "Open connection" -> Foxglove WebSocket, ws://HOST:8765) shows the camera, the map
and the tracked features live:

    python -m parasight_client.foxglove_bridge --socket /tmp/parasight.sock
    python -m parasight_client.foxglove_bridge --tcp robot:7300 --token-file token --host 0.0.0.0 --allow-remote

| topic | schema | from |
|---|---|---|
| /tf | foxglove.FrameTransform map -> camera | each tracking FramePose |
| /camera/pose | foxglove.PoseInFrame (frame map) | each tracking FramePose |
| /map/points | foxglove.PointCloud (x y z, frame map) | the map, at most twice a second |
| /map/cameras | foxglove.PosesInFrame (the keyframes) | the map, with the points |
| /camera/image/compressed | foxglove.CompressedImage (JPEG, frame camera) | Preview |
| /camera/features | foxglove.PointCloud (pixel x y, confidence) | TrackBatch |

Tokens: the daemon's own rules hold for the bridge's connection to it (a Unix socket needs none, TCP
its token). Foxglove's WebSocket protocol has no authentication of its own, so the bridge listens on
127.0.0.1 unless --allow-remote is given with --host: whoever reaches that port sees the stream.
"""
import argparse
import struct
import sys
import time

from parasight_client import Client, Stream, parasight_pb2


def world_from_camera(cam_from_world):
    """(centre, world_from_cam quaternion x y z w) of a parasight.v1.Pose (cam_from_world)."""
    q = cam_from_world.rotation
    w, x, y, z = q.w, q.x, q.y, q.z
    norm = (w * w + x * x + y * y + z * z) ** 0.5 or 1.0
    w, x, y, z = w / norm, -x / norm, -y / norm, -z / norm  # the conjugate: world_from_cam
    t = cam_from_world.translation
    # centre = -R^T t = rotate t by the conjugate, negated
    tx, ty, tz = t.x, t.y, t.z
    # rotation of v by quaternion (w, x, y, z): v + 2 w (q x v) + 2 q x (q x v)
    cx = y * tz - z * ty
    cy = z * tx - x * tz
    cz = x * ty - y * tx
    rx = tx + 2 * (w * cx + y * cz - z * cy)
    ry = ty + 2 * (w * cy + z * cx - x * cz)
    rz = tz + 2 * (w * cz + x * cy - y * cx)
    return (-rx, -ry, -rz), (x, y, z, w)


class MapState:
    """The daemon's map kept up to date from MapSnapshot and MapDelta messages."""

    def __init__(self):
        self.version = 0
        self.points = {}   # id -> (x, y, z)
        self.cameras = {}  # frame id -> parasight.v1.Pose

    def apply(self, envelope):
        if envelope.HasField("map_snapshot"):
            m = envelope.map_snapshot
            self.points = {p.point_id: (p.position.x, p.position.y, p.position.z) for p in m.points}
            self.cameras = {c.frame_id: c.cam_from_world for c in m.cameras}
            self.version = m.version
            return True
        if envelope.HasField("map_delta"):
            d = envelope.map_delta
            for p in list(d.points_added) + list(d.points_updated):
                self.points[p.point_id] = (p.position.x, p.position.y, p.position.z)
            for pid in d.points_removed:
                self.points.pop(pid, None)
            for c in list(d.cameras_added) + list(d.cameras_updated):
                self.cameras[c.frame_id] = c.cam_from_world
            for cid in d.cameras_removed:
                self.cameras.pop(cid, None)
            self.version = d.version
            return True
        return False


class Bridge:
    def __init__(self, client, host, port, map_interval=0.5):
        import foxglove
        from foxglove.channels import (CompressedImageChannel, FrameTransformChannel, PointCloudChannel,
                                       PoseInFrameChannel, PosesInFrameChannel)
        self._foxglove = foxglove
        self.server = foxglove.start_server(name="parasight", host=host, port=port)
        self.tf = FrameTransformChannel("/tf")
        self.pose = PoseInFrameChannel("/camera/pose")
        self.points = PointCloudChannel("/map/points")
        self.cameras = PosesInFrameChannel("/map/cameras")
        self.image = CompressedImageChannel("/camera/image/compressed")
        self.features = PointCloudChannel("/camera/features")
        self.client = client
        self.map = MapState()
        self.map_interval = map_interval
        self._map_sent = 0.0
        self._map_dirty = False
        self.counts = {"poses": 0, "maps": 0, "images": 0, "features": 0}

    @property
    def port(self):
        return self.server.port

    def _stamp(self, ns):
        from foxglove.messages import Timestamp
        ns = max(0, int(ns))
        return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _publish_pose(self, pose):
        from foxglove.messages import FrameTransform, Pose, PoseInFrame, Quaternion, Vector3
        centre, q = world_from_camera(pose.cam_from_world)
        stamp = self._stamp(pose.device_time_ns)
        self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id="map", child_frame_id="camera",
                                   translation=Vector3(x=centre[0], y=centre[1], z=centre[2]),
                                   rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
        self.pose.log(PoseInFrame(timestamp=stamp, frame_id="map",
                                  pose=Pose(position=Vector3(x=centre[0], y=centre[1], z=centre[2]),
                                            orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))))
        self.counts["poses"] += 1

    def _cloud(self, xyz_rows, frame_id, names, stamp_ns):
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud, Pose, Quaternion, Vector3
        data = b"".join(struct.pack(f"<{len(names)}f", *row) for row in xyz_rows)
        fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementFieldNumericType.Float32)
                  for i, n in enumerate(names)]
        return PointCloud(timestamp=self._stamp(stamp_ns), frame_id=frame_id,
                          pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1)),
                          point_stride=4 * len(names), fields=fields, data=data)

    def _publish_map(self, now_ns):
        from foxglove.messages import Pose, PosesInFrame, Quaternion, Vector3
        self.points.log(self._cloud(list(self.map.points.values()), "map", ["x", "y", "z"], now_ns))
        poses = []
        for _, cam in sorted(self.map.cameras.items()):
            centre, q = world_from_camera(cam)
            poses.append(Pose(position=Vector3(x=centre[0], y=centre[1], z=centre[2]),
                              orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
        self.cameras.log(PosesInFrame(timestamp=self._stamp(now_ns), frame_id="map", poses=poses))
        self.counts["maps"] += 1

    def handle(self, envelope):
        if envelope.HasField("frame_pose"):
            pose = envelope.frame_pose
            if pose.status == parasight_pb2.POSE_TRACKING:
                self._publish_pose(pose)
        elif self.map.apply(envelope):
            self._map_dirty = True
        elif envelope.HasField("preview"):
            from foxglove.messages import CompressedImage
            p = envelope.preview
            self.image.log(CompressedImage(timestamp=self._stamp(p.device_time_ns), frame_id="camera",
                                           data=p.jpeg, format="jpeg"))
            self.counts["images"] += 1
        elif envelope.HasField("track_batch"):
            t = envelope.track_batch
            rows = [(pt.x, pt.y, pt.confidence) for pt in t.points]
            self.features.log(self._cloud(rows, "camera", ["x", "y", "confidence"], t.device_time_ns))
            self.counts["features"] += 1
        now = time.monotonic()
        if self._map_dirty and now - self._map_sent >= self.map_interval:
            self._publish_map(time.time_ns())
            self._map_sent = now
            self._map_dirty = False

    def run(self, stop=None):
        self.client.subscribe([Stream.POSES, Stream.MAP, Stream.PREVIEW, Stream.TRACKS])
        for envelope in self.client.messages(timeout=1.0 if stop else None):
            self.handle(envelope)
            if stop is not None and stop.is_set():
                break

    def close(self):
        self.server.stop()
        self.client.close()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--socket", help="the daemon's Unix socket")
    parser.add_argument("--tcp", help="HOST:PORT of the daemon's TCP listener")
    parser.add_argument("--token", default="", help="the daemon's token (TCP)")
    parser.add_argument("--token-file", help="read the token from this file")
    parser.add_argument("--host", default="127.0.0.1", help="where Foxglove connects (default: this machine only)")
    parser.add_argument("--port", type=int, default=8765, help="Foxglove WebSocket port (0: any free one)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a --host other than loopback (Foxglove's protocol has no authentication)")
    args = parser.parse_args(argv)
    if bool(args.socket) == bool(args.tcp):
        parser.error("give exactly one of --socket and --tcp")
    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.allow_remote:
        parser.error(f"--host {args.host} lets anyone who reaches it watch the stream; add --allow-remote to mean it")
    try:
        import foxglove  # noqa: F401
    except ImportError:
        print("parasight foxglove bridge: foxglove-sdk is not installed (pip install foxglove-sdk)", file=sys.stderr)
        return 2
    token = open(args.token_file).read().strip() if args.token_file else args.token
    if args.socket:
        client = Client.connect_unix(args.socket, client_name="parasight-foxglove-bridge")
    else:
        host, port = args.tcp.rsplit(":", 1)
        client = Client.connect_tcp(host, int(port), token, client_name="parasight-foxglove-bridge")
    bridge = Bridge(client, args.host, args.port)
    print(f"parasight foxglove bridge: ws://{args.host}:{bridge.port} (Foxglove: Open connection -> Foxglove WebSocket)",
          file=sys.stderr, flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
    print(f"parasight foxglove bridge: the daemon closed; sent {bridge.counts}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
