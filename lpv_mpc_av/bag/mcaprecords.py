"""MCAP's records at the byte level, for the damage-tolerant scan (:mod:`.mcapscan`): the
opcodes, the exceptions the ``mcap`` record parsers raise on malformed bytes, chunk decompression
(zstd, lz4) and :func:`_read_chunk`, which parses a Chunk record from its own inner lengths and
checks everything in it (sizes, CRC, the records inside), and :func:`read_summary` (the schemas and
channels of an intact summary section).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from io import BytesIO

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x08, 0x0C, 0x0F
_NAMES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
          0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
          0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex",
          0x0E: "SummaryOffset", 0x0F: "DataEnd"}
_DATA_OPS = (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_METADATA,
             0x09, OP_DATA_END)
MAX_RECORD = 4 * 2**30
try:
    from mcap.exceptions import McapError as _McapError
except ImportError:  # pragma: no cover
    _McapError = ValueError
# what the mcap record parsers raise on malformed bytes
_PARSE = (ValueError, struct.error, UnicodeDecodeError, IndexError, EOFError, _McapError)
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_FOOTER_LEN = 9 + 20


def _stream(body):
    from mcap.data_stream import ReadDataStream
    return ReadDataStream(BytesIO(bytes(body)))


def _u64(buf, pos) -> int:
    return struct.unpack_from("<Q", buf, pos)[0]


def _decompress(compression: bytes, data, size: int) -> bytes:
    if compression == b"zstd":
        import zstandard
        try:
            out = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"zstd decompression failed ({exc})") from None
    elif compression == b"lz4":
        import lz4.frame
        try:
            out = lz4.frame.decompress(bytes(data))
        except Exception as exc:  # noqa: BLE001 - lz4 raises RuntimeError
            raise ValueError(f"lz4 decompression failed ({exc})") from None
    elif compression == b"":
        out = bytes(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise ValueError(f"uncompressed size {len(out)} != recorded {size}")
    return out


@dataclass
class _Chunk:
    end: int            # offset just past the chunk record
    outer_ok: bool      # the record's length field agrees with the chunk's own lengths
    records: list       # parsed Schema/Channel/Message records, in order
    size: int = 0       # uncompressed bytes


def _read_chunk(buf, pos: int, size: int, validate_crcs: bool, known_channels) -> _Chunk:
    """Parse the Chunk record at ``pos`` from its inner lengths and check everything in it;
    ValueError naming what is wrong."""
    from mcap.records import Channel, Message, Schema
    b = pos + 9
    if b + 32 > size:
        raise ValueError("chunk header runs past the end of the file")
    t0, t1, usize = struct.unpack_from("<QQQ", buf, b)
    crc, clen = struct.unpack_from("<II", buf, b + 24)
    if clen > 16 or b + 32 + clen + 8 > size:
        raise ValueError("bad compression field")
    compression = bytes(buf[b + 32:b + 32 + clen])
    if compression not in _COMPRESSIONS:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    rstart = b + 32 + clen + 8
    rlen = _u64(buf, rstart - 8)
    end = rstart + rlen
    if end > size:
        raise ValueError("chunk data runs past the end of the file")
    # an uncompressed size far beyond any compression ratio is damage (and must not make the
    # decompressor allocate it)
    if t0 > t1 or usize > MAX_RECORD or (compression and usize > max(2**20, 4096 * rlen)) \
            or (not compression and usize != rlen):
        raise ValueError("implausible chunk header")
    data = _decompress(compression, buf[rstart:end], usize)
    if validate_crcs and crc != 0:
        computed = zlib.crc32(data)
        if computed != crc:
            raise ValueError(f"chunk CRC mismatch (stored {crc:#010x}, computed {computed:#010x})")
    records, p, n = [], 0, len(data)
    local = set()
    while p < n:
        if p + 9 > n:
            raise ValueError("record header runs past the end of the chunk")
        op, length = data[p], _u64(data, p + 1)
        if p + 9 + length > n:
            raise ValueError(f"{_NAMES.get(op, hex(op))} record runs past the end of the chunk")
        body = data[p + 9:p + 9 + length]
        try:
            if op == OP_SCHEMA:
                rec = Schema.read(_stream(body))
            elif op == OP_CHANNEL:
                rec = Channel.read(_stream(body))
                local.add(rec.id)
            elif op == OP_MESSAGE:
                rec = Message.read(_stream(body), len(body))
                if not (t0 <= rec.log_time <= t1):
                    raise ValueError("log time outside the chunk's time range")
                if known_channels is not None and rec.channel_id not in local \
                        and rec.channel_id not in known_channels:
                    raise ValueError(f"message on unknown channel {rec.channel_id}")
            else:
                raise ValueError(f"{_NAMES.get(op, hex(op))} record inside a chunk")
        except _PARSE as exc:
            raise ValueError(f"undecodable {_NAMES.get(op, hex(op))} record in the chunk "
                             f"({exc or type(exc).__name__})") from None
        records.append((op, rec))
        p += 9 + length
    return _Chunk(end=end, outer_ok=(_u64(buf, pos + 1) == end - pos - 9), records=records,
                  size=usize)


def read_summary(buf, size: int):
    """(schemas, channels) by id from the summary section when the footer at the end is intact, else None."""
    from mcap.records import Channel, Schema
    if size < 8 + _FOOTER_LEN + 8 or bytes(buf[size - 8:]) != MAGIC:
        return None
    f = size - 8 - _FOOTER_LEN
    if buf[f] != OP_FOOTER or _u64(buf, f + 1) != 20:
        return None
    start = _u64(buf, f + 9)
    if not 8 <= start <= f:
        return None
    schemas, channels = {}, {}
    p = start
    try:
        while p < f:
            op, length = buf[p], _u64(buf, p + 1)
            if p + 9 + length > f:
                return None
            body = buf[p + 9:p + 9 + length]
            if op == OP_SCHEMA:
                s = Schema.read(_stream(body))
                schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = Channel.read(_stream(body))
                channels[c.id] = c
            p += 9 + length
    except _PARSE:
        return None
    return schemas, channels
