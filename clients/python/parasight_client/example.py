"""Example: print every pose parasightd streams, one line each (frame id, device time, status), and
with --map a line per map update: "map VERSION BASE +ADDED ~UPDATED -REMOVED points, +CAMERAS cameras"."""
import argparse

from parasight_client import Client, Stream, parasight_pb2


def main():
    parser = argparse.ArgumentParser(description="Print the poses a running parasightd streams.")
    parser.add_argument("--socket", help="the daemon's Unix socket")
    parser.add_argument("--tcp", help="HOST:PORT of a TCP listener")
    parser.add_argument("--token", default="", help="token for TCP")
    parser.add_argument("--count", type=int, default=0, help="stop after N poses (0 = until the daemon closes)")
    parser.add_argument("--map", action="store_true", help="also print a line per map delta or snapshot")
    args = parser.parse_args()
    if bool(args.socket) == bool(args.tcp):
        parser.error("give exactly one of --socket and --tcp")
    if args.socket:
        client = Client.connect_unix(args.socket, client_name="parasight-py-subscribe")
    else:
        host, port = args.tcp.rsplit(":", 1)
        client = Client.connect_tcp(host, port, args.token, client_name="parasight-py-subscribe")
    with client:
        client.subscribe([Stream.POSES, Stream.MAP] if args.map else [Stream.POSES])
        seen = 0
        for message in client.messages(timeout=10):
            if message.HasField("frame_pose"):
                pose = message.frame_pose
                print(pose.frame_id, pose.device_time_ns, parasight_pb2.PoseStatus.Name(pose.status), flush=True)
                seen += 1
                if args.count and seen >= args.count:
                    break
            elif message.HasField("map_delta"):
                d = message.map_delta
                print("map", d.version, d.base_version, f"+{len(d.points_added)}", f"~{len(d.points_updated)}",
                      f"-{len(d.points_removed)}", "points,", f"+{len(d.cameras_added)}", "cameras", flush=True)
            elif message.HasField("map_snapshot"):
                m = message.map_snapshot
                print("map", m.version, "snapshot", len(m.points), "points,", len(m.cameras), "cameras", flush=True)


if __name__ == "__main__":
    main()
