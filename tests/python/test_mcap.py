"""MCAP written by parasight, read by the `mcap` Python packages (a reader we did not write): a
recording (`parasight record --format mcap`) whose every channel decodes and whose replay gives the
same map as the .psrec recording of the same frames, and the map (`map.mcap`) in Foxglove's schemas."""
import json
import struct

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from test_cli import run


def decoded_by_topic(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = dict(summary.statistics.channel_message_counts)
        by_topic = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((schema.name, decoded))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    topics = {c.id: c.topic for c in summary.channels.values()}
    return by_topic, {topics[k]: v for k, v in counts.items()}, metadata


def test_an_mcap_recording_decodes_everywhere_and_replays_to_the_same_map_as_psrec(parasight, tmp_path):
    source = "synthetic:room?frames=40&noise=0.5"
    mcap, psrec = tmp_path / "room.mcap", tmp_path / "room.psrec"
    assert run(parasight, "record", source, "--out", mcap).returncode == 0
    assert run(parasight, "record", source, "--out", psrec).returncode == 0
    by_topic, counts, metadata = decoded_by_topic(mcap)
    assert counts == {"/parasight/frames": 40, "/camera/image": 40}
    assert {len(v) for v in by_topic.values()} == {40}
    schema, frame = by_topic["/parasight/frames"][0]
    assert schema == "parasight.capture.v1.RecordedFrame" and frame.pixel_format == "GREY"
    assert len(frame.payload) == 640 * 480
    schema, image = by_topic["/camera/image"][0]
    assert schema == "foxglove.RawImage" and image.encoding == "mono8" and image.data == frame.payload
    assert metadata["parasight.recording"]["uri"] == source

    maps = {}
    for name, recording in (("mcap", mcap), ("psrec", psrec)):
        out = tmp_path / name
        result = run(parasight, "reconstruct", f"replay:{recording}", "--out", out, timeout=600)
        assert result.returncode == 0, result.stderr
        maps[name] = ((out / "poses.tum").read_text(), (out / "points.ply").read_text())
    assert maps["mcap"] == maps["psrec"]

    # The map, in Foxglove's schemas and as the protocol's snapshot.
    report = json.loads((tmp_path / "mcap" / "report.json").read_text())
    by_topic, counts, _ = decoded_by_topic(tmp_path / "mcap" / "map.mcap")
    assert counts["/tf"] == 40 and counts["/parasight/map"] == 1
    _, snapshot = by_topic["/parasight/map"][0]
    assert len(snapshot.points) == report["points"] and len(snapshot.cameras) == 40
    _, cloud = by_topic["/map/points"][0]
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "grey"]
    assert len(cloud.data) == cloud.point_stride * report["points"]
    first = struct.unpack_from("<3f", cloud.data, 0)
    assert abs(first[0] - snapshot.points[0].position.x) < 1e-4
    _, poses = by_topic["/camera/poses"][0]
    assert len(poses.poses) == 40 and poses.frame_id == "map"
