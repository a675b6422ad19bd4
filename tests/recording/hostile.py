"""Hostile MCAP files, written record by record: chunk bombs, chunks that lie about their size,
deep or huge JSON, log times beyond int64, lying record lengths, and random mutations.

``hostile_file(path, case)`` writes one of :data:`CASES`; ``mutations(data, rng, n)`` yields
``n`` damaged copies of a file's bytes. The files hold a few good messages beside the bad part,
so a reader that skips the bad part still has something to read.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Schema, Statistics

from phalanx.recording import codec
from phalanx.scenario.schema import scenario_to_json
from phalanx.wire import keys
from phalanx.wire.messages import Truth, WorldMeta, pack_f32
from tests.recording import synthetic

MAGIC = b"\x89MCAP0\r\n"
FLEET = "paper"
GiB = 2**30


def _schemas_and_channels() -> list[Schema | Channel]:
    """Truth on channel 1, world/meta on channel 2."""
    out: list[Schema | Channel] = []
    for cid, (cls, topic) in enumerate([(Truth, keys.truth(FLEET)), (WorldMeta, keys.world_meta(FLEET))], start=1):
        data = codec.json_schema_bytes(cls)
        out.append(Schema(id=cid, name=codec.schema_name(cls), encoding=codec.SCHEMA_ENCODING, data=data))
        out.append(Channel(id=cid, topic=topic, message_encoding=codec.MESSAGE_ENCODING, schema_id=cid, metadata={}))
    return out


def meta_json() -> bytes:
    scn = synthetic.scenario()
    return codec.encode_json(WorldMeta(fleet=FLEET, stamp=0.0, sensor=scn.sensor, scenario_json=scenario_to_json(scn)))


def truth_json(stamp: float, n: int = 4) -> bytes:
    p = np.zeros(2 * n)
    return codec.encode_json(
        Truth(stamp=stamp, positions=pack_f32(p), headings=pack_f32(np.zeros(n)), velocities=pack_f32(p))
    )


def _records_bytes(records) -> bytes:
    b = RecordBuilder()
    for r in records:
        r.write(b)
    return b.end()


def _good_chunk(t0_ns: int, count: int = 5, data: list[bytes] | None = None, times: list[int] | None = None) -> Chunk:
    payloads = data or [truth_json(t0_ns / 1e9 + 0.1 * k) for k in range(count)]
    stamps = times or [t0_ns + 100_000_000 * k for k in range(len(payloads))]
    msgs = [Message(channel_id=2, sequence=0, log_time=t0_ns, publish_time=t0_ns, data=meta_json())]
    msgs += [
        Message(channel_id=1, sequence=k, log_time=t, publish_time=t, data=d)
        for k, (t, d) in enumerate(zip(stamps, payloads))
    ]
    raw = _records_bytes([*_schemas_and_channels(), *msgs])
    return Chunk(
        compression="zstd",
        data=zstandard.ZstdCompressor().compress(raw),
        message_start_time=min(stamps),
        message_end_time=max(stamps),
        uncompressed_crc=0,
        uncompressed_size=len(raw),
    )


def _zeros_zstd(n: int) -> bytes:
    """A zstd frame of ``n`` zero bytes, made in pieces (a 1.5 GiB one is ~50 KB)."""
    c = zstandard.ZstdCompressor(level=3)
    out = c.compressobj(size=n)
    piece = bytes(16 * 2**20)
    parts, left = [], n
    while left:
        k = min(left, len(piece))
        parts.append(out.compress(piece[:k]))
        left -= k
    parts.append(out.flush())
    return b"".join(parts)


def _bomb(decompressed: int, declared: int) -> Chunk:
    return Chunk(
        compression="zstd",
        data=_zeros_zstd(decompressed),
        message_start_time=10**9,
        message_end_time=10**9,
        uncompressed_crc=0,
        uncompressed_size=declared,
    )


def write_mcap(path: Path, chunks: list[Chunk], *, indexed: bool = True, tail: bytes = b"") -> None:
    """An MCAP file of ``chunks`` (each written as it is, lies included), with a summary and a
    chunk index when ``indexed`` (else as a crashed writer leaves it), then ``tail`` bytes."""
    b = RecordBuilder()
    b.write(MAGIC)
    Header(profile="", library="phalanx-hostile-test").write(b)
    index = []
    for c in chunks:
        start = b.count
        c.write(b)
        index.append((start, b.count - start, c))
    if indexed:
        DataEnd(data_section_crc=0).write(b)
        summary_start = b.count
        for r in _schemas_and_channels():
            r.write(b)
        Statistics(
            message_count=1,
            schema_count=2,
            channel_count=2,
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(chunks),
            message_start_time=min(c.message_start_time for c in chunks),
            message_end_time=max(c.message_end_time for c in chunks),
            channel_message_counts={1: 1, 2: 1},
        ).write(b)
        for start, length, c in index:
            ChunkIndex(
                message_start_time=c.message_start_time,
                message_end_time=c.message_end_time,
                chunk_start_offset=start,
                chunk_length=length,
                message_index_offsets={},
                message_index_length=0,
                compression=c.compression,
                compressed_size=len(c.data),
                uncompressed_size=c.uncompressed_size,
            ).write(b)
        Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0).write(b)
        b.write(MAGIC)
    Path(path).write_bytes(b.end() + tail)


def _lying_record_length() -> bytes:
    """A record header that claims 2^62 bytes follow."""
    return struct.pack("<BQ", 0x05, 2**62) + b"\x00" * 64


CASES = {
    # a 1.5 GiB chunk of zeros in a small file, declared as what it is
    "chunk-bomb": lambda: ([_good_chunk(0), _bomb(int(1.5 * GiB), int(1.5 * GiB)), _good_chunk(2 * 10**9)], b""),
    # a chunk that declares 1 KiB and decompresses to 256 MiB
    "chunk-lies-small": lambda: ([_good_chunk(0), _bomb(256 * 2**20, 1024), _good_chunk(2 * 10**9)], b""),
    # JSON nested 100k deep, and one of 20 MB
    "deep-json": lambda: ([_good_chunk(0), _good_chunk(10**9, data=[b"[" * 100_000 + b"]" * 100_000])], b""),
    "huge-json": lambda: (
        [
            _good_chunk(0),
            _good_chunk(10**9, data=[b'{"type":"truth","stamp":1.0,"positions":[' + b"0," * 10**7 + b"0]}"]),
        ],
        b"",
    ),
    # a message logged at 2^64-1 ns
    "log-time-2-64": lambda: ([_good_chunk(0), _good_chunk(10**9, count=1, times=[2**64 - 1])], b""),
    # a record that claims to be longer than the file
    "lying-record-length": lambda: ([_good_chunk(0)], _lying_record_length()),
}


def hostile_file(path: Path, case: str, *, indexed: bool = True) -> Path:
    chunks, tail = CASES[case]()
    write_mcap(path, chunks, indexed=indexed and not tail, tail=tail)
    return path


def mutations(data: bytes, rng: np.random.Generator, n: int) -> Iterator[tuple[str, bytes]]:
    """``n`` damaged copies of ``data``: bytes flipped, cut short, big numbers written over it,
    a stretch repeated."""
    size = len(data)
    for k in range(n):
        kind = k % 4
        buf = bytearray(data)
        if kind == 0:
            for i in rng.integers(8, size, int(rng.integers(1, 40))):
                buf[i] ^= int(rng.integers(1, 256))
            yield f"flip-{k}", bytes(buf)
        elif kind == 1:
            yield f"cut-{k}", bytes(buf[: int(rng.integers(9, size))])
        elif kind == 2:
            for i in rng.integers(8, size - 8, int(rng.integers(1, 6))):
                buf[i : i + 8] = struct.pack("<Q", [2**64 - 1, 2**63, 2**40, 2**31][int(rng.integers(4))])
            yield f"big-{k}", bytes(buf)
        else:
            a = int(rng.integers(8, size - 1))
            b = int(rng.integers(a, min(size, a + 4096)))
            yield f"repeat-{k}", bytes(buf[:b] + buf[a:b] + buf[b:])
