"""Record-by-record scan of an MCAP file that survives truncation and damage.

Unlike a summary-based reader this needs no footer: it walks the records from the start, checks
every chunk (decompression, sizes, CRC, the records inside) and, when it meets damage (a bad
magic, a record whose length or opcode is garbage, a chunk that does not check out),
resynchronises on the next record that validates, so that every intact chunk after the damage is
still read. A chunk whose outer length field is damaged is read from its own inner lengths.
Schemas and channels come from the data section and, when the footer is intact, from the summary
too (so messages of a chunk whose channel definitions were in a damaged chunk are kept). It is
the base of ``bag repair`` (rebuild metadata.yaml / a clean MCAP), ``bag info`` without metadata,
``bag validate`` (strict: the first problem raises) and ``play --skip-damaged``.
"""
from __future__ import annotations

import mmap
import pathlib
import re
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field

from .errors import BagCorruptError, BagTruncatedError
from .mcaprecords import (_DATA_OPS, _NAMES, _PARSE, MAGIC, MAX_RECORD, OP_CHANNEL, OP_CHUNK, OP_DATA_END,
                          OP_FOOTER, OP_HEADER, OP_MESSAGE, OP_MESSAGE_INDEX, OP_METADATA, OP_SCHEMA, _read_chunk,
                          _stream, _u64, read_summary)


@dataclass
class McapScan:
    path: pathlib.Path
    size: int = 0
    profile: str = ""
    library: str = ""
    schemas: dict = field(default_factory=dict)      # id -> mcap.records.Schema
    channels: dict = field(default_factory=dict)     # id -> mcap.records.Channel
    counts: Counter = field(default_factory=Counter)  # channel id -> messages
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0
    chunk_bytes: int = 0                             # uncompressed bytes of the chunks read
    bad_chunks: list = field(default_factory=list)   # (offset, reason, chunk number) skipped
    damage: list = field(default_factory=list)       # (offset, reason) of every problem met
    metadata: list = field(default_factory=list)     # (name, dict), in file order
    data_end_offset: int = 0                         # end of the last complete data record
    data_end_seen: bool = False
    footer_seen: bool = False
    summary_read: bool = False                       # schemas/channels also from the summary
    lost_messages: int = 0                           # messages on channels never defined
    problem: str | None = None                       # the first problem, if any
    problem_offset: int | None = None

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def complete(self) -> bool:
        """Footer and closing magic present, nothing skipped: a cleanly closed file."""
        return self.footer_seen and self.problem is None and not self.bad_chunks

    def topic_counts(self) -> dict[str, int]:
        return {ch.topic: self.counts.get(cid, 0) for cid, ch in self.channels.items()}

    def schema_for(self, channel):
        return self.schemas.get(channel.schema_id)

    def rosbag2_records(self) -> list[dict]:
        """The key/values of the file's ``rosbag2`` metadata records, in file order."""
        return [data for name, data in self.metadata if name == "rosbag2"]

    def rosbag2_metadata(self) -> dict:
        """Merged key/values of the file's ``rosbag2`` metadata records (later ones win)."""
        out: dict = {}
        for data in self.rosbag2_records():
            out.update(data)
        return out

    def bag_metadata(self):
        """The last parseable ``serialized_metadata`` as a BagMetadata, or None."""
        from . import metadata as md_mod
        from .errors import MetadataError
        for data in reversed(self.rosbag2_records()):
            text = data.get("serialized_metadata")
            if text:
                try:
                    return md_mod.from_serialized(text)
                except MetadataError:
                    continue
        return None


_CANDIDATES = re.compile(rb"[\x06\x0c\x0f]")
_CANDIDATES_UNCHUNKED = re.compile(rb"[\x03\x04\x05\x06\x0c\x0f]")


def scan_mcap(path, *, validate_crcs: bool = True, strict: bool = False, on_message=None,
              on_record=None, into: McapScan | None = None) -> McapScan:
    """Walk ``path`` record by record.

    ``on_message(channel, message)`` is called for every readable message in file order (a
    message whose channel is only defined later in the file, or only in the summary, comes when
    its channel is known), and ``on_record(opcode, record)`` for every data-section
    Schema/Channel/Metadata/Message. Non-strict (repair, info, skip-damaged play): damage is
    listed in ``damage`` (``problem`` is the first), damaged chunks in ``bad_chunks``, and the
    scan resynchronises on the next valid record; a truncated tail ends it. Strict (validate):
    the first problem raises BagCorruptError / BagTruncatedError naming it and its byte offset.
    ``into``: a fresh McapScan to fill (lets callbacks look at schemas/channels seen so far).
    """
    path = pathlib.Path(path)
    scan = into if into is not None else McapScan(path=path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise BagCorruptError(f"cannot open {path}: {exc.strerror}", path=path) from None
    with f:
        f.seek(0, 2)
        scan.size = f.tell()
        if scan.size == 0:
            _fail(scan, strict, "file is empty", 0, truncated=True)
            return scan
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            _Walker(scan, buf, validate_crcs, strict, on_message, on_record).run()
        finally:
            buf.close()
    return scan


def _fail(scan, strict, msg, offset, truncated=False):
    scan.damage.append((offset, msg))
    if scan.problem is None:
        scan.problem, scan.problem_offset = msg, offset
    if strict:
        cls = BagTruncatedError if truncated else BagCorruptError
        raise cls(f"{scan.path.name}: {msg} at byte {offset}", path=scan.path, offset=offset)


class _Walker:
    def __init__(self, scan, buf, validate_crcs, strict, on_message, on_record):
        self.scan, self.buf, self.size = scan, buf, scan.size
        self.validate_crcs, self.strict = validate_crcs, strict
        self.on_message, self.on_record = on_message, on_record
        self.orphans: list = []            # (channel id, Message) whose channel is not known yet
        self.summary = ({}, {})
        self.top_level_messages = False

    def fail(self, msg, offset, truncated=False):
        _fail(self.scan, self.strict, msg, offset, truncated)

    # --- records -------------------------------------------------------------------------
    def channel(self, cid):
        ch = self.scan.channels.get(cid)
        if ch is None and cid in self.summary[1]:
            ch = self.scan.channels[cid] = self.summary[1][cid]
            sid = ch.schema_id
            if sid and sid not in self.scan.schemas and sid in self.summary[0]:
                self.scan.schemas[sid] = self.summary[0][sid]
        return ch

    def known_channels(self):
        return set(self.scan.channels) | set(self.summary[1])

    def deliver(self, op, rec):
        scan = self.scan
        if op == OP_SCHEMA:
            scan.schemas[rec.id] = rec
        elif op == OP_CHANNEL:
            scan.channels[rec.id] = rec
        elif op == OP_MESSAGE:
            ch = self.channel(rec.channel_id)
            if ch is None:
                self.orphans.append(rec)
                return
            self.message(ch, rec)
            return
        elif op == OP_METADATA:
            scan.metadata.append((rec.name, dict(rec.metadata)))
        if self.on_record is not None:
            self.on_record(op, rec)

    def message(self, ch, rec):
        scan = self.scan
        scan.counts[rec.channel_id] += 1
        t = rec.log_time
        scan.start_ns = t if scan.start_ns is None else min(scan.start_ns, t)
        scan.end_ns = t if scan.end_ns is None else max(scan.end_ns, t)
        if self.on_record is not None:
            self.on_record(OP_MESSAGE, rec)
        if self.on_message is not None:
            self.on_message(ch, rec)

    def parse_top(self, op, body):
        from mcap.records import Channel, Message, Metadata, Schema
        try:
            if op == OP_SCHEMA:
                return Schema.read(_stream(body))
            if op == OP_CHANNEL:
                return Channel.read(_stream(body))
            if op == OP_MESSAGE:
                return Message.read(_stream(body), len(body))
            if op == OP_METADATA:
                rec = Metadata.read(_stream(body))
                return rec
        except _PARSE as exc:
            raise ValueError(f"undecodable {_NAMES.get(op, hex(op))} record "
                             f"({exc or type(exc).__name__})") from None
        return None

    # --- resynchronisation ---------------------------------------------------------------
    def valid_at(self, p) -> bool:
        """Does a data record that checks out start at ``p``?"""
        buf, size = self.buf, self.size
        if p + 9 > size:
            return False
        op, length = buf[p], _u64(buf, p + 1)
        if op == OP_CHUNK:
            try:
                _read_chunk(buf, p, size, True, None)
                return True
            except _PARSE:
                return False
        if length > size - p - 9:
            return False
        if op == OP_DATA_END:
            return length == 4
        if op in (OP_METADATA, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            try:
                rec = self.parse_top(op, buf[p + 9:p + 9 + length])
            except ValueError:
                return False
            if op == OP_MESSAGE and rec.channel_id not in self.known_channels():
                return False
            nxt = p + 9 + length  # and the record after it must at least look like one
            if nxt == size:
                return True
            return nxt + 9 <= size and buf[nxt] in _DATA_OPS and _u64(buf, nxt + 1) <= size - nxt - 9
        return False

    def resync(self, start) -> int | None:
        pattern = _CANDIDATES_UNCHUNKED if (self.top_level_messages and not self.scan.chunks) \
            else _CANDIDATES
        for m in pattern.finditer(self.buf, start):
            p = m.start()
            if p + 9 <= self.size and _u64(self.buf, p + 1) <= self.size and self.valid_at(p):
                return p
        return None

    # --- the walk ------------------------------------------------------------------------
    def run(self):
        scan, buf, size = self.scan, self.buf, self.size
        head = bytes(buf[:8])
        pos = 8
        if head != MAGIC:
            if len(head) < 8 and MAGIC.startswith(head):
                self.fail("file ends inside the magic", len(head), truncated=True)
                return
            self.fail("not an MCAP file (bad magic)", 0)
        if not self.strict:
            summary = read_summary(buf, size)
            if summary is not None:
                scan.summary_read = True
                self.summary = summary
        scan.data_end_offset = pos
        while True:
            if pos >= size:
                self.fail("file ends without a footer (writer did not finish)", pos, truncated=True)
                break
            if pos + 9 > size:
                self.fail("file ends inside a record header", pos, truncated=True)
                break
            op, length = buf[pos], _u64(buf, pos + 1)
            if scan.data_end_seen:
                if self.summary_record(op, length, pos):
                    break
                pos += 9 + length
                continue
            nxt = None
            if op == OP_CHUNK:
                nxt = self.chunk(pos, length)
            elif op in _NAMES and length <= size - pos - 9:
                nxt = self.record(op, length, pos)
                if nxt == -1:
                    break  # footer in the data section: done
            if nxt is None:
                nxt = self.damaged(op, length, pos)
                if nxt is None:
                    break
            pos = nxt
            if not scan.data_end_seen:
                scan.data_end_offset = pos
        for rec in self.orphans:  # channels defined after their messages
            ch = self.channel(rec.channel_id)
            if ch is None:
                scan.lost_messages += 1
            else:
                self.message(ch, rec)
        if scan.lost_messages:
            self.fail(f"{scan.lost_messages} messages on channels that are defined nowhere in "
                      "the readable file were dropped", 0)

    def damaged(self, op, length, pos):
        """Damage at ``pos``: resynchronise; returns where to go on, or None to stop."""
        if self.strict:
            if op in _NAMES and length <= MAX_RECORD and pos + 9 + length > self.size:
                self.fail(f"file ends inside a {_NAMES[op]} record", pos, truncated=True)
            self.fail(f"bad record (opcode {op:#04x}, length {length})", pos)
        nxt = self.resync(pos + 1)
        if nxt is None:
            if op in _NAMES and pos + 9 + length > self.size:
                self.fail(f"file ends inside a {_NAMES[op]} record", pos, truncated=True)
            else:
                self.fail(f"bad record (opcode {op:#04x}, length {length}); nothing readable after it",
                          pos)
            return None
        self.fail(f"bad record (opcode {op:#04x}, length {length}); resynchronised at byte {nxt}", pos)
        return nxt

    def chunk(self, pos, length):
        scan = self.scan
        try:
            ch = _read_chunk(self.buf, pos, self.size, self.validate_crcs, None)
        except _PARSE as exc:
            reason = str(exc) or type(exc).__name__
            if self.strict:
                self.fail(f"damaged chunk: {reason}", pos)
            end = pos + 9 + length
            # framing intact (the next record checks out): skip this chunk only
            if length <= self.size - pos - 9 and (end == self.size or self.valid_at(end)
                                                  or self.plausible_after_chunk(end)):
                scan.bad_chunks.append((pos, reason, scan.chunks + len(scan.bad_chunks) + 1))
                self.fail(f"damaged chunk at byte {pos}: {reason}", pos)
                return end
            return None
        if not ch.outer_ok:
            self.fail(f"Chunk record length field damaged ({length}, the chunk holds "
                      f"{ch.end - pos - 9} bytes); read from its own lengths", pos)
        scan.chunks += 1
        scan.chunk_bytes += ch.size
        for op, rec in ch.records:
            self.deliver(op, rec)
        return ch.end

    def plausible_after_chunk(self, end):
        """A MessageIndex (which follows a chunk) with a sane length."""
        buf = self.buf
        return end + 9 <= self.size and buf[end] == OP_MESSAGE_INDEX and \
            _u64(buf, end + 1) <= self.size - end - 9

    def record(self, op, length, pos):
        """A top-level data record; returns the next offset, None if damaged, -1 at a footer."""
        from mcap.records import Header
        scan, buf = self.scan, self.buf
        body = buf[pos + 9:pos + 9 + length]
        if op == OP_HEADER:
            try:
                h = Header.read(_stream(body))
            except _PARSE:
                return None
            scan.profile, scan.library = h.profile, h.library
        elif op == OP_DATA_END:
            if length != 4:
                return None
            scan.data_end_seen = True
            if self.validate_crcs:
                stored = struct.unpack_from("<I", buf, pos + 9)[0]
                if stored and not scan.damage:
                    with memoryview(buf) as mv, mv[:pos] as data:
                        computed = zlib.crc32(data)
                    if stored != computed:
                        self.fail(f"data section CRC mismatch (stored {stored:#010x}, computed "
                                  f"{computed:#010x})", pos)
        elif op == OP_FOOTER:
            scan.footer_seen = True
            return -1
        elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_METADATA):
            try:
                rec = self.parse_top(op, body)
            except ValueError as exc:
                if self.strict:
                    self.fail(str(exc), pos)
                return None
            if op == OP_MESSAGE:
                self.top_level_messages = True
            self.deliver(op, rec)
        elif op not in (OP_MESSAGE_INDEX, 0x09):
            return None  # summary-only records in the data section: damage
        return pos + 9 + length

    def summary_record(self, op, length, pos) -> bool:
        """Summary section: only the footer matters. True when the walk is over."""
        from mcap.records import Footer
        scan, buf, size = self.scan, self.buf, self.size
        if op in _NAMES and length <= MAX_RECORD and pos + 9 + length > size:
            self.fail(f"file ends inside a {_NAMES[op]} record of the summary (no footer)", pos,
                      truncated=True)
            return True
        if op not in _NAMES:
            self.fail("damaged summary section (the data section before it was read)", pos)
            return True
        if op != OP_FOOTER:
            return False
        scan.footer_seen = True
        try:
            footer = Footer.read(_stream(buf[pos + 9:pos + 9 + length]))
        except _PARSE:
            self.fail("undecodable footer", pos)
            return True
        if self.validate_crcs and footer.summary_crc and footer.summary_start:
            if footer.summary_start > pos:
                self.fail("footer points past itself", pos)
                return True
            summary = bytes(buf[footer.summary_start:pos + 9 + 16])
            if zlib.crc32(summary) != footer.summary_crc:
                self.fail("summary CRC mismatch", footer.summary_start)
                return True
        end = pos + 9 + length
        tail = bytes(buf[end:end + 8])
        if tail != MAGIC:
            self.fail("footer is not followed by the closing magic", end, truncated=len(tail) < 8)
        elif end + 8 < size:
            self.fail("trailing bytes after the closing magic", end + 8)
        return True
