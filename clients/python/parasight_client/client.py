"""The wire format: each parasight.v1.Envelope is preceded by its length as a base-128 varint (as
protobuf's delimited functions write it). This module frames and unframes messages on a socket."""
import enum
import socket

from . import parasight_pb2

PROTOCOL_MAJOR = 1
DEFAULT_MAX_MESSAGE_BYTES = 16 << 20


class ProtocolError(Exception):
    """The daemon refused us (its Error message) or sent something that is not parasight.v1."""


class Stream(enum.IntEnum):
    POSES = parasight_pb2.STREAM_POSES
    TRACKS = parasight_pb2.STREAM_TRACKS
    MAP = parasight_pb2.STREAM_MAP
    STATS = parasight_pb2.STREAM_STATS
    EVENTS = parasight_pb2.STREAM_EVENTS
    PREVIEW = parasight_pb2.STREAM_PREVIEW


def _varint(value):
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def write_delimited(sock, envelope):
    body = envelope.SerializeToString()
    sock.sendall(_varint(len(body)) + body)


class _Reader:
    def __init__(self, sock, max_message_bytes):
        self._sock = sock
        self._buffer = bytearray()
        self._max = max_message_bytes

    def _fill(self):
        chunk = self._sock.recv(65536)
        if not chunk:
            return False
        self._buffer.extend(chunk)
        return True

    def read(self):
        """The next Envelope, or None when the daemon closed the connection between messages."""
        while True:
            length, used = 0, 0
            for i, byte in enumerate(self._buffer[:5]):
                length |= (byte & 0x7F) << (7 * i)
                if not byte & 0x80:
                    used = i + 1
                    break
            else:
                if len(self._buffer) >= 5:
                    raise ProtocolError("malformed length prefix")
            if used:
                if length > self._max:
                    raise ProtocolError(f"message of {length} bytes exceeds the limit of {self._max}")
                if len(self._buffer) >= used + length:
                    body = bytes(self._buffer[used:used + length])
                    del self._buffer[:used + length]
                    return parasight_pb2.Envelope.FromString(body)
            if not self._fill():
                if self._buffer:
                    raise ProtocolError("connection closed in the middle of a message")
                return None


def read_delimited(sock, max_message_bytes=DEFAULT_MAX_MESSAGE_BYTES):
    """Reads one Envelope from a blocking socket (None at a clean end of stream)."""
    return _Reader(sock, max_message_bytes).read()


class Client:
    """One connection to parasightd. Use connect_unix() or connect_tcp(); it greets the daemon."""

    def __init__(self, sock, token="", client_name="parasight_client"):
        self._sock = sock
        self._reader = _Reader(sock, DEFAULT_MAX_MESSAGE_BYTES)
        hello = parasight_pb2.Envelope()
        hello.hello.version.major = PROTOCOL_MAJOR
        hello.hello.client_name = client_name
        hello.hello.token = token
        write_delimited(sock, hello)
        answer = self._reader.read()
        if answer is None or answer.HasField("error"):
            message = answer.error.message if answer is not None else "connection closed"
            sock.close()
            raise ProtocolError(f"parasightd refused the connection: {message}")
        if not answer.HasField("welcome"):
            sock.close()
            raise ProtocolError("expected welcome")
        self.welcome = answer.welcome

    @classmethod
    def connect_unix(cls, path, **kwargs):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(str(path))
        return cls(sock, **kwargs)

    @classmethod
    def connect_tcp(cls, host, port, token, **kwargs):
        sock = socket.create_connection((host, int(port)))
        return cls(sock, token=token, **kwargs)

    def subscribe(self, streams, decimation=1):
        message = parasight_pb2.Envelope()
        message.subscribe.streams.extend(int(s) for s in streams)
        message.subscribe.decimation = decimation
        write_delimited(self._sock, message)

    def request(self, request_id, **fields):
        """Sends a ControlRequest, e.g. request(1, get_map_snapshot={})."""
        message = parasight_pb2.Envelope()
        message.control_request.request_id = request_id
        for name, value in fields.items():
            getattr(message.control_request, name).SetInParent()
            for key, v in value.items():
                setattr(getattr(message.control_request, name), key, v)
        write_delimited(self._sock, message)

    def send(self, envelope):
        """Sends any Envelope a client may send (e.g. a ControlRequest with nested messages)."""
        write_delimited(self._sock, envelope)

    def messages(self, timeout=None):
        """Yields Envelopes until the daemon closes the connection (or `timeout` seconds of silence)."""
        self._sock.settimeout(timeout)
        while True:
            try:
                message = self._reader.read()
            except socket.timeout:
                return
            if message is None:
                return
            yield message

    def close(self):
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
