"""An MCAP file of ROS 2 messages (profile `ros2`, schemas `ros2msg`, messages CDR, chunks zstd), written so
that a writer killed at any moment leaves a file whose every completed episode reads back: each `commit`
closes the chunk in progress and appends everything since the last commit in one write(2).

mcap and mcap-ros2-support are core dependencies (light, pure Python); docs/recordings.md.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from schemas.errors import SarlError
from services.recording.cdr import encoder
from services.recording.ros2_frames import RosMessage
from services.recording.ros2_msgs import definition

INSTALL_HINT = "recordings need mcap and mcap-ros2-support, sarl's own dependencies: pip install -e ."


class RecordingError(SarlError, RuntimeError):
    """A recording cannot be written or read; the message names the file and what is wrong."""


def require_mcap():
    """mcap's Writer class; RecordingError naming the packages when they are not installed."""
    try:
        import mcap_ros2.decoder  # noqa: F401  # the reader's decoder, checked here so both fail alike
        from mcap.writer import Writer
    except ImportError:
        raise RecordingError(INSTALL_HINT) from None
    return Writer


class _CommitStream:
    """What mcap's writer writes to: bytes pile up in memory until `flush`, which appends them to the file
    in one write(2), so that the file only ever grows by whole commits."""

    def __init__(self, fd: int):
        self.fd, self.pending, self.written = fd, bytearray(), 0

    def write(self, data: bytes) -> int:
        self.pending += data
        return len(data)

    def tell(self) -> int:
        return self.written + len(self.pending)

    def flush(self) -> None:
        data, self.pending = bytes(self.pending), bytearray()
        done = 0
        while done < len(data):  # one write(2) for a regular file; more only if the kernel cuts it short
            done += os.write(self.fd, data[done:])
        self.written += len(data)


class McapRecording:
    """`write` messages in stamp order per topic, `commit` at each episode's end, `close` once. Messages
    are encoded by `cdr.encoder` (held to mcap-ros2-support's bytes by a test)."""

    def __init__(self, path: Path):
        writer_type = require_mcap()
        from mcap.writer import CompressionType

        try:
            self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise RecordingError(f"cannot write the recording {path}: {exc.strerror}") from None
        self.path, self.stream = path, _CommitStream(self.fd)
        self.writer = writer_type(self.stream, compression=CompressionType.ZSTD)
        self.writer.start(profile="ros2", library="sarl")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.count = 0
        self.stream.flush()  # the header: even an empty recording is a readable MCAP

    def write(self, message: RosMessage) -> None:
        channel = self.channels.get(message.topic)
        if channel is None:
            schema = self.schemas.get(message.datatype)
            if schema is None:
                schema = self.schemas[message.datatype] = self.writer.register_schema(
                    message.datatype, "ros2msg", definition(message.datatype).encode()
                )
            channel = self.channels[message.topic] = self.writer.register_channel(message.topic, "cdr", schema)
        self.writer.add_message(channel, log_time=message.stamp_ns, data=encoder(message.datatype)(message.message),
                                publish_time=message.stamp_ns, sequence=self.count)  # fmt: skip
        self.count += 1

    def commit(self) -> None:
        self.writer.flush()  # ends the chunk in progress and writes it: one write(2) through the stream

    def close(self) -> None:
        self.writer.finish()
        self.stream.flush()
        os.close(self.fd)


MAGIC = b"\x89MCAP0\r\n"


def ends_whole(path: Path) -> bool:
    """True if `path` is MCAP's magic and whole records, with or without its closing magic (a recording
    whose writer was killed ends after its last commit); RecordingError naming the offset where a record
    is cut short or the magic is missing."""
    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(8) != MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at its start)")
        at = 8
        while at < size:
            if size - at == 8:  # the closing magic of a finished recording
                f.seek(at)
                if f.read(8) == MAGIC:
                    return True
            f.seek(at)
            head = f.read(9)
            if len(head) < 9 or at + 9 + int.from_bytes(head[1:], "little") > size:
                raise RecordingError(f"{path}: truncated: the record at byte {at} of {size} is cut short")
            at += 9 + int.from_bytes(head[1:], "little")
    return False


def read_messages(path: Path) -> Iterator[tuple[str, str, object, int]]:
    """(topic, datatype, decoded message, log time ns) of every message in `path`, in file order. A
    recording whose writer was killed reads up to its last commit; RecordingError for one cut short inside
    a record, or that is not MCAP."""
    require_mcap()
    from mcap.exceptions import EndOfFile, McapError
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    finished = ends_whole(path)
    with path.open("rb") as f:
        reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
        try:
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                yield channel.topic, schema.name, decoded, message.log_time
        except EndOfFile:
            if finished:
                raise RecordingError(f"{path}: ends before its summary") from None
        except (McapError, ValueError) as exc:
            raise RecordingError(f"{path}: not a readable recording ({type(exc).__name__}: {exc})") from None


def write_bag(recording: Path, bag: Path) -> Path:
    """A ROS 2 bag directory `bag` (the recording, hard-linked or copied, and the metadata.yaml that
    `ros2 bag play` and `ros2 bag info` read, rosbag2's format version 5 as Humble writes it) from a
    finished recording. Returns the metadata file. RecordingError if `bag` exists or the recording does not
    read. The YAML is written in its JSON form, which every YAML reader takes."""
    import json
    import shutil

    if bag.exists():
        raise RecordingError(f"{bag} already exists: a bag is made in a new directory")
    counts: dict[tuple[str, str], int] = {}
    first = last = None
    for topic, datatype, _, t in read_messages(recording):
        counts[(topic, datatype)] = counts.get((topic, datatype), 0) + 1
        first, last = (t if first is None else min(first, t)), (t if last is None else max(last, t))
    bag.mkdir(parents=True)
    inside = bag / f"{bag.name}_0.mcap"
    try:
        os.link(recording, inside)
    except OSError:
        shutil.copyfile(recording, inside)
    start, duration = first or 0, (last - first) if first is not None else 0
    info = {"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "mcap", "relative_file_paths": [inside.name],
        "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": topic, "type": datatype, "serialization_format": "cdr",
                                "offered_qos_profiles": ""}, "message_count": n}
            for (topic, datatype), n in sorted(counts.items())],
        "compression_format": "", "compression_mode": "",
        "files": [{"path": inside.name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": sum(counts.values())}],
    }}  # fmt: skip
    meta = bag / "metadata.yaml"
    meta.write_text(json.dumps(info, indent=1) + "\n")
    return meta
