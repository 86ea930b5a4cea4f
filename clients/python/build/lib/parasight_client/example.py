"""Example: print every pose parasightd streams, one line each."""
import argparse

from parasight_client import Client, Stream, parasight_pb2


def main():
    parser = argparse.ArgumentParser(description="Print the poses a running parasightd streams.")
    parser.add_argument("--socket", help="the daemon's Unix socket")
    parser.add_argument("--tcp", help="HOST:PORT of a TCP listener")
    parser.add_argument("--token", default="", help="token for TCP")
    parser.add_argument("--count", type=int, default=0, help="stop after N poses (0 = until the daemon closes)")
    args = parser.parse_args()
    if bool(args.socket) == bool(args.tcp):
        parser.error("give exactly one of --socket and --tcp")
    if args.socket:
        client = Client.connect_unix(args.socket, client_name="parasight-py-subscribe")
    else:
        host, port = args.tcp.rsplit(":", 1)
        client = Client.connect_tcp(host, port, args.token, client_name="parasight-py-subscribe")
    with client:
        client.subscribe([Stream.POSES])
        seen = 0
        for message in client.messages(timeout=10):
            if message.HasField("frame_pose"):
                pose = message.frame_pose
                print(pose.frame_id, pose.device_time_ns, parasight_pb2.PoseStatus.Name(pose.status), flush=True)
                seen += 1
                if args.count and seen >= args.count:
                    break


if __name__ == "__main__":
    main()
