"""Recover a rosbag2 MCAP bag whose recorder was killed: ``contiro bag reindex BAG``.

A killed recorder leaves an MCAP file without summary and footer, maybe cut inside a record,
and no ``metadata.yaml``. :func:`scan_mcap` reads such a file record by record from the start
(the MCAP data section is a plain sequence of ``opcode u8, length u64, body`` records) and
yields the schemas, channels and messages of every complete record, unpacking chunks; it stops
at the first record that is cut, fails its chunk checksum or does not parse, and says where
and why. :func:`reindex_bag` streams what it found into a new bag with the same writer the
recorder uses (so the result is an ordinary indexed MCAP file with ``metadata.yaml``), then
puts it in place of the killed file, which is kept as ``<name>.mcap.unterminated``.

Reading and repair are pure Python over the files (rosbags); nothing here imports rclpy.
"""

from __future__ import annotations

import shutil
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from contiro_bringup.bag_format import open_writer

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_DATA_END = 0x0F

_RECORD_HEAD = struct.Struct('<BQ')
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_MESSAGE_HEAD = struct.Struct('<HIQQ')  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct('<QQQI')  # start, end [ns], uncompressed size, uncompressed crc
#: A record longer than this is taken as garbage, not allocated (rosbags' chunks are ~1 MiB).
_MAX_RECORD_BYTES = 1 << 31


class McapCorrupt(ValueError):
    """A record that is complete but does not parse."""


@dataclass(frozen=True)
class McapSchema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class McapChannel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class McapMessage:
    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class ScanResult:
    """How far a scan got: ``terminated`` means a valid footer and closing magic were read."""

    path: Path
    size_bytes: int
    good_bytes: int = 0  # end of the last complete record taken
    terminated: bool = False
    stop_reason: str = ''
    chunks: int = 0
    messages: int = 0


class _Cursor:
    """Reads fields from one record body; any overrun is a corrupt record."""

    def __init__(self, body: bytes) -> None:
        self.body = body
        self.pos = 0

    def take(self, size: int) -> bytes:
        if size < 0 or self.pos + size > len(self.body):
            raise McapCorrupt(f'field of {size} bytes overruns a {len(self.body)} byte record')
        out = self.body[self.pos : self.pos + size]
        self.pos += size
        return out

    def u16(self) -> int:
        return int(_U16.unpack(self.take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack(self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack(self.take(8))[0])

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode('utf-8')
        except UnicodeDecodeError as error:
            raise McapCorrupt(f'string is not UTF-8: {error}') from None

    def rest(self) -> bytes:
        return self.take(len(self.body) - self.pos)


def _parse_schema(body: bytes) -> McapSchema:
    cursor = _Cursor(body)
    schema = McapSchema(cursor.u16(), cursor.string(), cursor.string(), cursor.take(cursor.u32()))
    if schema.id == 0:
        raise McapCorrupt('schema id 0 is reserved')
    return schema


def _parse_channel(body: bytes) -> McapChannel:
    cursor = _Cursor(body)
    channel_id, schema_id = cursor.u16(), cursor.u16()
    topic, encoding = cursor.string(), cursor.string()
    entries = _Cursor(cursor.take(cursor.u32()))
    metadata: dict[str, str] = {}
    while entries.pos < len(entries.body):
        key = entries.string()
        metadata[key] = entries.string()
    return McapChannel(channel_id, schema_id, topic, encoding, metadata)


def _parse_message(body: bytes) -> McapMessage:
    if len(body) < _MESSAGE_HEAD.size:
        raise McapCorrupt(f'message record of {len(body)} bytes is shorter than its header')
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
    return McapMessage(channel_id, sequence, log_time, publish_time, body[_MESSAGE_HEAD.size :])


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        import sys

        if sys.version_info >= (3, 14):
            from compression import zstd
        else:
            from backports import zstd
        return bytes(zstd.decompress(data))
    if compression == 'lz4':
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise McapCorrupt(f'unknown chunk compression {compression!r}')


def _chunk_records(body: bytes) -> list[tuple[int, bytes]]:
    cursor = _Cursor(body)
    _start, _end, size, crc = _CHUNK_HEAD.unpack(cursor.take(_CHUNK_HEAD.size))
    compression = cursor.string()
    raw = _decompress(cursor.take(cursor.u64()), compression, size)
    if len(raw) != size:
        raise McapCorrupt(f'chunk holds {len(raw)} bytes, its header says {size}')
    if crc and zlib.crc32(raw) != crc:
        raise McapCorrupt('chunk checksum mismatch')
    records: list[tuple[int, bytes]] = []
    pos = 0
    while pos < len(raw):
        if pos + _RECORD_HEAD.size > len(raw):
            raise McapCorrupt('record header cut inside a chunk')
        opcode, length = _RECORD_HEAD.unpack_from(raw, pos)
        pos += _RECORD_HEAD.size
        if pos + length > len(raw):
            raise McapCorrupt('record cut inside a chunk')
        records.append((opcode, raw[pos : pos + length]))
        pos += length
    return records


Item = McapSchema | McapChannel | McapMessage


@dataclass
class _Items:
    """Schemas, channels and messages of one complete top-level record, in file order."""

    items: list[Item] = field(default_factory=list)

    def add(self, opcode: int, body: bytes) -> None:
        if opcode == OP_SCHEMA:
            self.items.append(_parse_schema(body))
        elif opcode == OP_CHANNEL:
            self.items.append(_parse_channel(body))
        elif opcode == OP_MESSAGE:
            self.items.append(_parse_message(body))
        # message indexes, metadata, attachments, statistics: rebuilt by the writer or unused


def scan_mcap(path: str | Path, result: ScanResult | None = None) -> Iterator[Item]:
    """Yield every schema, channel and message of the complete records of an MCAP file.

    Fills ``result`` (pass one to read it after the iteration) with how far the scan got.
    Items of a chunk are yielded only once the whole chunk has been read and checked, so a cut
    or corrupt chunk contributes nothing.
    """
    path = Path(path)
    size = path.stat().st_size
    scan = result if result is not None else ScanResult(path, size)
    scan.path, scan.size_bytes = path, size
    with path.open('rb') as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            scan.stop_reason = 'no MCAP magic at the start'
            return
        scan.good_bytes = len(MAGIC)
        in_data = True
        while True:
            offset = stream.tell()
            head = stream.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                scan.stop_reason = (
                    'end of file' if not head else f'record header cut at byte {offset}'
                )
                return
            opcode, length = _RECORD_HEAD.unpack(head)
            if length > min(_MAX_RECORD_BYTES, size - offset - _RECORD_HEAD.size):
                scan.stop_reason = (
                    f'record 0x{opcode:02x} at byte {offset} cut: {length} bytes announced, '
                    f'{size - offset - _RECORD_HEAD.size} left'
                )
                return
            body = stream.read(length)
            if opcode == OP_FOOTER:
                closing = stream.read(len(MAGIC))
                scan.terminated = closing == MAGIC
                scan.good_bytes = stream.tell() if scan.terminated else offset
                scan.stop_reason = 'footer' if scan.terminated else 'footer without closing magic'
                return
            if not in_data:  # summary section: repeats schemas and channels, no messages
                scan.good_bytes = stream.tell()
                continue
            items = _Items()
            try:
                if opcode == OP_CHUNK:
                    for inner_opcode, inner_body in _chunk_records(body):
                        items.add(inner_opcode, inner_body)
                else:
                    items.add(opcode, body)
            except McapCorrupt as error:
                scan.stop_reason = f'record 0x{opcode:02x} at byte {offset} corrupt: {error}'
                return
            if opcode == OP_DATA_END:
                in_data = False
            scan.chunks += opcode == OP_CHUNK
            for item in items.items:
                scan.messages += isinstance(item, McapMessage)
                yield item
            scan.good_bytes = stream.tell()


def is_terminated(path: str | Path) -> bool:
    """True when an MCAP file ends in a footer record and the closing magic."""
    path = Path(path)
    size = path.stat().st_size
    footer_size = _RECORD_HEAD.size + 20  # summary start u64, summary offset start u64, crc u32
    if size < 2 * len(MAGIC) + footer_size:
        return False
    with path.open('rb') as stream:
        stream.seek(size - len(MAGIC) - footer_size)
        tail = stream.read()
    opcode, length = _RECORD_HEAD.unpack_from(tail)
    return opcode == OP_FOOTER and length == 20 and tail.endswith(MAGIC)


@dataclass
class ReindexResult:
    path: Path
    scans: list[ScanResult]
    counts: dict[str, int]
    kept: list[Path]  # the files replaced, kept beside the bag
    rewritten: bool

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _bag_files(bag: Path) -> list[Path]:
    """The MCAP files of a bag: those metadata.yaml names, else every ``*.mcap`` in it."""
    metadata = bag / 'metadata.yaml'
    if metadata.exists():
        info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
        if info.get('storage_identifier') != 'mcap':
            raise ValueError(f'{bag}: only MCAP bags can be reindexed here')
        listed = [bag / name for name in info.get('relative_file_paths', [])]
        if listed and all(p.exists() for p in listed):
            return listed
    # A reindex interrupted after it set the old files aside: start again from those.
    files = sorted(bag.glob('*.mcap')) or sorted(bag.glob('*.mcap.unterminated'))
    if not files:
        if list(bag.glob('*.db3')):
            raise ValueError(f'{bag}: only MCAP bags can be reindexed here (this one is sqlite3)')
        raise FileNotFoundError(f'{bag}: no .mcap file in it')
    return files


def _qos(channel: McapChannel) -> list[Qos]:
    text = channel.metadata.get('offered_qos_profiles', '')
    return parse_qos(text) if text else []


def _type_hash(type_name: str) -> str:
    try:
        return str(_TYPESTORE.hash_rihs01(type_name))
    except Exception as error:
        raise ValueError(
            f'{type_name}: not in the Jazzy type store, so its type hash is unknown ({error})'
        ) from None


_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def needs_reindex(bag: str | Path) -> bool:
    """True when the bag lacks metadata.yaml or one of its MCAP files has no footer."""
    bag = Path(bag)
    return not (bag / 'metadata.yaml').exists() or not all(
        is_terminated(p) for p in _bag_files(bag)
    )


def reindex_bag(bag: str | Path, force: bool = False) -> ReindexResult:
    """Rebuild a killed recorder's bag from its complete records (see the module docstring).

    A bag that is complete already is left as it is unless ``force``. The new bag is written
    beside the old one first, so a reindex that is itself interrupted changes nothing.
    """
    bag = Path(bag)
    if not bag.is_dir():
        raise FileNotFoundError(f'{bag}: not a bag directory')
    files = _bag_files(bag)
    if not force and not needs_reindex(bag):
        complete: dict[str, int] = {}
        with Reader(bag) as reader:
            for connection in reader.connections:
                complete[connection.topic] = complete.get(connection.topic, 0) + connection.msgcount
        return ReindexResult(bag, [], complete, [], rewritten=False)

    staging_root = bag.parent / f'.{bag.name}.reindex'
    shutil.rmtree(staging_root, ignore_errors=True)
    staging_root.mkdir()
    staged = staging_root / bag.name
    writer = open_writer(staged, StoragePlugin.MCAP)
    scans: list[ScanResult] = []
    counts: dict[str, int] = {}
    try:
        connections: dict[tuple[str, str], Connection] = {}
        for path in files:
            scan = ScanResult(path, 0)
            scans.append(scan)
            schemas: dict[int, McapSchema] = {}
            channels: dict[int, Connection] = {}
            topics: dict[int, str] = {}
            for item in scan_mcap(path, scan):
                if isinstance(item, McapSchema):
                    schemas[item.id] = item
                elif isinstance(item, McapChannel):
                    schema = schemas.get(item.schema_id)
                    if schema is None:
                        raise ValueError(f'{path}: channel {item.topic} names no known schema')
                    key = (item.topic, schema.name)
                    if key not in connections:
                        connections[key] = writer.add_connection(
                            item.topic,
                            schema.name,
                            msgdef=schema.data.decode('utf-8'),
                            rihs01=_type_hash(schema.name),
                            serialization_format=item.message_encoding,
                            offered_qos_profiles=_qos(item),
                        )
                        counts[item.topic] = 0
                    channels[item.id] = connections[key]
                    topics[item.id] = item.topic
                else:
                    connection = channels.get(item.channel_id)
                    if connection is None:
                        raise ValueError(f'{path}: a message on unknown channel {item.channel_id}')
                    writer.write(connection, item.log_time_ns, item.data)
                    counts[topics[item.channel_id]] += 1
        writer.close()
    except BaseException:
        writer.abort()
        shutil.rmtree(staging_root, ignore_errors=True)
        raise

    kept: list[Path] = []
    for path in files:
        if path.name.endswith('.unterminated'):  # set aside by an interrupted reindex
            kept.append(path)
            continue
        target = path.with_name(path.name + '.unterminated')
        number = 1
        while target.exists():
            target = path.with_name(f'{path.name}.unterminated.{number}')
            number += 1
        path.rename(target)
        kept.append(target)
    old_metadata = bag / 'metadata.yaml'
    if old_metadata.exists():
        old_metadata.rename(bag / 'metadata.yaml.before-reindex')
    for produced in staged.iterdir():
        produced.rename(bag / produced.name)
    shutil.rmtree(staging_root, ignore_errors=True)
    return ReindexResult(bag, scans, counts, kept, rewritten=True)
