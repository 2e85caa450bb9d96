"""MCAP reader: ROS 2 (CDR) and Foxglove protobuf channels, indexed or truncated files.

An indexed file is scanned once chunk by chunk; frames keep (chunk, record) references and a
small cache of decompressed chunks makes both sequential and random access cheap. A file whose
summary is missing or damaged (a recorder that crashed, a copy cut short) is read linearly up to
the first damaged record, with payloads spilled to a temp file.
"""

from __future__ import annotations

import io
import json
import threading
from pathlib import Path
from typing import Any, Callable

from mcap.reader import make_reader
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.data_stream import ReadDataStream
from mcap.stream_reader import breakup_chunk

from ventura_viz.errors import RecordingError
from ventura_viz.io.messages import (
    PayloadAccess,
    SpillFile,
    TopicScan,
    build_recording,
    is_small_type,
)
from ventura_viz.io.recording import LRUCache, Recording

MCAP_MAGIC = b"\x89MCAP0\r\n"


def _decoder_factories() -> list:
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

    return [Ros2Decoders(), ProtobufDecoders()]


class _Decoders:
    """Per-channel message decoders, made once from the channel's schema."""

    def __init__(self) -> None:
        self._factories = _decoder_factories()

    def for_channel(self, channel: Channel, schema: Schema | None) -> Callable[[bytes], Any]:
        enc = channel.message_encoding
        if enc == "json":
            return lambda data: json.loads(data)
        for f in self._factories:
            dec = f.decoder_for(enc, schema)
            if dec is not None:
                return dec
        return None


def read_chunk_at(f, offset: int) -> Chunk:
    """The Chunk record whose opcode byte is at `offset` (skip opcode and length)."""
    f.seek(offset + 1 + 8)
    return Chunk.read(ReadDataStream(f))


class ChunkPayloads(PayloadAccess):
    """Payloads of an indexed MCAP addressed as (chunk offset, record number)."""

    def __init__(self, path: Path, cache_chunks: int = 8):
        self._path = path
        self._file = open(path, "rb")
        self._lock = threading.Lock()
        self._cache = LRUCache(cache_chunks)

    def _load(self, offset: int) -> list:
        with self._lock:
            chunk = read_chunk_at(self._file, offset)
        return [r.data if isinstance(r, Message) else None for r in breakup_chunk(chunk)]

    def get(self, ref: tuple[int, int]) -> bytes:
        offset, k = ref
        return self._cache.get_or_make(offset, lambda: self._load(offset))[k]


def _scan_indexed(path: Path, summary, f
                  ) -> tuple[dict[str, TopicScan], PayloadAccess, int, list[int]]:
    """Scan every chunk the index names; a damaged chunk is skipped (its offset returned) and
    the others are read."""
    decoders = _Decoders()
    scans: dict[str, TopicScan] = {}
    by_channel: dict[int, TopicScan | None] = {}
    payloads = ChunkPayloads(path)

    def scan_for(channel_id: int) -> TopicScan | None:
        if channel_id not in by_channel:
            ch = summary.channels[channel_id]
            schema = summary.schemas.get(ch.schema_id)
            dec = decoders.for_channel(ch, schema)
            name = schema.name if schema is not None else ch.message_encoding
            by_channel[channel_id] = None
            if dec is not None:
                by_channel[channel_id] = scans.setdefault(ch.topic, TopicScan(ch.topic, name, dec))
        return by_channel[channel_id]

    n = 0
    damaged: list[int] = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        try:
            records = list(breakup_chunk(read_chunk_at(f, ci.chunk_start_offset)))
        except Exception:  # bad length, bad compression, bad CRC: lose this chunk only
            damaged.append(int(ci.chunk_start_offset))
            continue
        for k, rec in enumerate(records):
            if not isinstance(rec, Message):
                continue
            s = scan_for(rec.channel_id)
            if s is None:
                continue
            n += 1
            if is_small_type(s.msgtype):
                s.add_small(rec.log_time, rec.data)
            else:
                s.add_ref(rec.log_time, (ci.chunk_start_offset, k))
    return scans, payloads, n, damaged


def _decompress_prefix(compression: str, data: bytes) -> bytes:
    """As much of a chunk's records as a (possibly cut short) compressed buffer holds."""
    try:
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except Exception:  # damaged inside the compressed stream: nothing from this chunk
        return b""
    return data


def _complete_records(data: bytes) -> list:
    """The Schema, Channel and Message records at the start of a chunk's records, up to the
    first one that is cut short."""
    out, pos, n = [], 0, len(data)
    while pos + 9 <= n:
        op = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if pos + 9 + length > n:
            break
        stream = ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length]))
        try:
            if op == Opcode.MESSAGE:
                out.append(Message.read(stream, length))
            elif op == Opcode.CHANNEL:
                out.append(Channel.read(stream))
            elif op == Opcode.SCHEMA:
                out.append(Schema.read(stream))
        except Exception:  # a damaged record: what came before is kept
            break
        pos += 9 + length
    return out


def _partial_chunk(content: bytes) -> list:
    """Records of a Chunk whose content was cut short (a recorder that died mid-chunk)."""
    stream = ReadDataStream(io.BytesIO(content))
    try:
        stream.read8(), stream.read8(), stream.read8(), stream.read4()
        compression = stream.read_prefixed_string()
        stream.read8()
    except Exception:
        return []
    return _complete_records(_decompress_prefix(compression, content[stream.count:]))


def _top_level_records(f, size: int):
    """(record or None, truncated) for each top-level record of an MCAP file read in order:
    a Chunk is broken up into its records; the record cut short by the end of the file (or
    damaged) ends the reading, a cut-short Chunk still giving its complete records."""
    f.seek(len(MCAP_MAGIC))
    pos = len(MCAP_MAGIC)
    readers = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata}
    while pos + 9 <= size:
        head = f.read(9)
        op, length = head[0], int.from_bytes(head[1:9], "little")
        if op == Opcode.FOOTER:
            return
        content = f.read(min(length, max(0, size - pos - 9)))
        pos += 9 + len(content)
        cut = len(content) < length
        if op == Opcode.CHUNK:
            try:
                if cut:
                    raise ValueError("cut short")
                records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(content))))
            except Exception:
                for rec in _partial_chunk(content):
                    yield rec, False
                yield None, True
                return
            for rec in records:
                yield rec, False
        elif cut:
            yield None, True
            return
        elif op == Opcode.MESSAGE:
            yield Message.read(ReadDataStream(io.BytesIO(content)), length), False
        elif op in readers:
            try:
                yield readers[op].read(ReadDataStream(io.BytesIO(content))), False
            except Exception:
                yield None, True
                return
    if pos < size:
        yield None, True


def _scan_linear(path: Path) -> tuple[dict[str, TopicScan], PayloadAccess, int, bool, dict]:
    """Read records in order until the end or the first damaged record; a chunk cut short
    still gives the messages it holds whole."""
    decoders = _Decoders()
    scans: dict[str, TopicScan] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, TopicScan | None] = {}
    spill = SpillFile()
    n = 0
    truncated = False
    metadata: dict[str, Any] = {}

    def handle(rec) -> None:
        nonlocal n
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            dec = decoders.for_channel(rec, schemas.get(rec.schema_id))
            sch = schemas.get(rec.schema_id)
            name = sch.name if sch is not None else rec.message_encoding
            channels[rec.id] = (scans.setdefault(rec.topic, TopicScan(rec.topic, name, dec))
                                if dec is not None else None)
        elif isinstance(rec, Message):
            s = channels.get(rec.channel_id)
            if s is None:
                return
            n += 1
            if is_small_type(s.msgtype):
                s.add_small(rec.log_time, rec.data)
            else:
                s.add_ref(rec.log_time, spill.add(rec.data))
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)

    size = path.stat().st_size
    with open(path, "rb") as f:
        for rec, cut in _top_level_records(f, size):
            if cut:
                truncated = True
            elif rec is not None:
                handle(rec)
    return scans, spill, n, truncated, metadata


def read_mcap(path: Path, **topics: Any) -> Recording:
    """Open an MCAP file. `topics` are image_topic / pose_topic / camera_info_topic overrides."""
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError("not an MCAP file (bad magic bytes)", path)
    summary = None
    f = open(path, "rb")
    try:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except Exception:  # damaged footer/summary: fall back to the linear read below
            summary = None
        metadata: dict[str, Any] = {"warnings": []}
        if summary is not None and summary.chunk_indexes:
            scans, payloads, n, damaged = _scan_indexed(path, summary, f)
            if damaged:
                metadata["warnings"].append(
                    f"{len(damaged)} damaged chunk(s) skipped (at byte offset "
                    f"{', '.join(map(str, damaged[:5]))}{' ...' if len(damaged) > 5 else ''}); "
                    f"recovered {n} message(s) from the others")
                metadata["recovered_messages"] = n
            mcap_meta = {}
            try:
                for m in reader.iter_metadata():
                    mcap_meta[m.name] = dict(m.metadata)
            except Exception:
                pass
            metadata["mcap_metadata"] = mcap_meta
        else:
            scans, payloads, n, truncated, metadata["mcap_metadata"] = _scan_linear(path)
            if truncated or summary is None:
                metadata["warnings"].append(
                    f"file is truncated or has no index; recovered {n} message(s)")
                metadata["recovered_messages"] = n
    finally:
        f.close()
    encodings = {s.msgtype for s in scans.values()}
    fmt = "mcap-protobuf" if any(e.startswith("foxglove.") for e in encodings) else "mcap-ros2"
    try:
        return build_recording(path, fmt, scans, payloads, metadata=metadata, **topics)
    except RecordingError as exc:
        if "recovered_messages" in metadata and "no image topic" in str(exc):
            raise RecordingError(f"truncated file: recovered {n} message(s) but no frame",
                                 path) from exc
        raise
