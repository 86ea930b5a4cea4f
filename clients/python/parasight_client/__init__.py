"""Client for parasightd: connect, say hello, subscribe, iterate over parasight.v1.Envelope messages."""
from .client import Client, ProtocolError, Stream, read_delimited, write_delimited
from . import parasight_pb2

__all__ = ["Client", "ProtocolError", "Stream", "read_delimited", "write_delimited", "parasight_pb2"]
