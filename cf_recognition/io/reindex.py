"""Rebuild a rosbag2 whose writer died (``cf-recognition reindex``), with ``rosbags`` only.

A writer killed mid-recording leaves a storage file without what its readers need: an mcap
without summary and footer (rosbags refuses a file without its end magic), an sqlite3 database
whose last transaction is rolled back, and no ``metadata.yaml`` in either case.
:func:`recover` reads what is complete:

- mcap: a whole file (its footer and summary intact) is read chunk by chunk from the
  summary's chunk index: a chunk damaged inside is skipped and named (``damaged``), every other
  one kept. A file without a usable summary (a killed writer's) is scanned from the start;
  every complete chunk (with its schemas, channels and messages) and every complete record
  outside chunks is kept; the scan stops at the first record cut short, so a torn last chunk
  is all that is lost (``truncated`` says where). ``BagWriter`` writes a chunk at least every
  ``FLUSH_PERIOD_S`` of data, which bounds that loss. The channels' offered QoS is kept.
- sqlite3: the database is copied (with its journal, which SQLite rolls back on opening the
  copy) and its committed messages are read, with each topic's offered QoS.

A bag whose writer is alive (``BagWriter``'s lock on its reserve file) is refused.

:func:`reindex` writes them, in log-time order, as a new finished bag through
:class:`~cf_recognition.io.bagio.BagWriter` (the same storage as the input unless told), and
never changes its input.
"""
from __future__ import annotations

import fcntl
import os
import shutil
import sqlite3
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.typesys import get_types_from_msg

from cf_recognition.errors import DatasetError
from cf_recognition.io.bagio import TYPESTORE, BagWriter
from cf_recognition.io.outputs import SPACE_RESERVE, check_output_path

_MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END = 0x0F
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')


@dataclass
class Recovered:
    """What could be read back from a storage file."""

    storage: str
    source: Path
    #: connection id -> (topic, msgtype, message definition text or '')
    connections: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    #: (log time ns, connection id, CDR bytes), in file order
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    #: why reading stopped early ('' if the file was read to its end)
    truncated: str = ''
    #: connection id -> the QoS profiles its publishers offered, as recorded
    qos: dict[int, list] = field(default_factory=dict)
    #: damage found inside a whole file (it has its end): what was skipped, and why
    damaged: list[str] = field(default_factory=list)
    #: messages the file's own statistics count (None: it has none, e.g. a killed writer's)
    expected_messages: int | None = None

    def counts(self) -> dict[str, int]:
        out = {topic: 0 for topic, _, _ in self.connections.values()}
        for _, cid, _ in self.messages:
            topic = self.connections[cid][0]
            out[topic] += 1
        return out


class _Short(Exception):
    """A record ends beyond the data: the file was cut there."""


class _Buf:
    def __init__(self, data: bytes | memoryview):
        self.data = memoryview(data)
        self.pos = 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise _Short()
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return _U16.unpack(self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack(self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode()

    def left(self) -> int:
        return len(self.data) - self.pos


def _records(buf: _Buf):
    """(op, body) of each complete record; _Short at a record cut off."""
    while buf.left():
        if buf.left() < 9:
            raise _Short()
        op = buf.take(1)[0]
        body = buf.take(buf.u64())
        yield op, body


def _decompress(compression: str, data: memoryview) -> bytes:
    # BagWriter never compresses chunks (compressed bags come finished from other writers)
    if compression == '':
        return bytes(data)
    raise DatasetError(f'mcap chunk compression {compression!r}: reindex rebuilds only '
                       'uncompressed chunks (what this package writes)')


def _channel_qos(metadata: memoryview) -> list:
    """The offered QoS profiles in a channel record's metadata map ([] if none or unreadable)."""
    from rosbags.rosbag2.metadata import parse_qos

    rec = _Buf(metadata)
    try:
        while rec.left():
            key, value = rec.string(), rec.string()
            if key == 'offered_qos_profiles':
                return parse_qos(value) if value else []
    except (_Short, UnicodeDecodeError, ValueError, TypeError, KeyError):
        return []
    except Exception:  # noqa: BLE001 - a damaged QoS text costs the QoS, not the messages
        return []
    return []


def _mcap_summary(data: memoryview) -> tuple[list[tuple[int, int]], int | None] | None:
    """From a whole mcap (its footer and summary intact): the (offset, length) of every chunk
    the summary indexes and the message count of its statistics; None when the file has no
    usable summary (a writer that died, or a summary that is damaged too)."""
    if len(data) < 8 + 37 or bytes(data[-8:]) != _MAGIC:
        return None
    footer = _Buf(data[-37:-8])
    if footer.take(1)[0] != _OP_FOOTER or footer.u64() != 20:
        return None
    summary_start = footer.u64()
    if not 8 < summary_start < len(data) - 37:
        return None
    chunks, count = [], None
    try:
        for op, body in _records(_Buf(data[summary_start:len(data) - 37])):
            rec = _Buf(body)
            if op == 0x08:        # chunk index
                rec.u64(), rec.u64()
                chunks.append((rec.u64(), rec.u64()))
            elif op == 0x0B:      # statistics
                count = rec.u64()
    except _Short:
        return None
    return chunks, count


def _read_mcap(path: Path) -> Recovered:
    out = Recovered('mcap', path)
    data = path.read_bytes()
    if not data:
        out.truncated = 'the file is empty (the writer died before its first chunk)'
        return out
    if len(data) < len(_MAGIC) and _MAGIC.startswith(data):
        out.truncated = 'the file ends inside its magic bytes'
        return out
    if data[:8] != _MAGIC:
        raise DatasetError(f'{path} is not an mcap file (bad magic)')
    schemas: dict[int, tuple[str, str]] = {}

    def handle(op: int, body: memoryview, in_chunk: bool) -> bool:
        rec = _Buf(body)
        if op == _OP_SCHEMA:
            sid = rec.u16()
            name, _encoding = rec.string(), rec.string()
            schemas[sid] = (name, bytes(rec.take(rec.u32())).decode())
        elif op == _OP_CHANNEL:
            cid, sid = rec.u16(), rec.u16()
            topic, _encoding = rec.string(), rec.string()
            msgtype, msgdef = schemas.get(sid, ('', ''))
            if not msgtype:
                raise DatasetError(f'{path}: channel {topic} refers to unknown schema {sid}')
            out.connections[cid] = (topic, msgtype, msgdef)
            out.qos[cid] = _channel_qos(rec.take(rec.u32()))
        elif op == _OP_MESSAGE:
            cid, _seq, log_time, _publish = rec.u16(), rec.u32(), rec.u64(), rec.u64()
            if cid not in out.connections:
                raise DatasetError(f'{path}: message on unknown channel {cid}')
            out.messages.append((log_time, cid, bytes(rec.take(rec.left()))))
        elif op == _OP_CHUNK and not in_chunk:
            _start, _end, _size, crc = rec.u64(), rec.u64(), rec.u64(), rec.u32()
            compression = rec.string()
            raw = _decompress(compression, rec.take(rec.u64()))
            if crc and zlib.crc32(raw) != crc:
                raise _Short()  # a torn chunk: treat like a cut-off record
            for inner_op, inner in _records(_Buf(raw)):
                handle(inner_op, inner, True)
        elif op in (_OP_DATA_END, _OP_FOOTER):
            return False
        return True

    summary = _mcap_summary(memoryview(data))
    if summary is not None and summary[0]:
        # A whole file: read chunk by chunk from its index, so damage in one chunk costs
        # that chunk only, and a whole file is never taken for one cut short.
        chunks, out.expected_messages = summary
        _read_indexed_chunks(out, memoryview(data), chunks, handle, schemas)
        return out
    buf = _Buf(data)
    buf.take(8)
    ended = False
    try:
        for op, body in _records(buf):
            # A chunk counts only as a whole: undo what a malformed one added, then stop.
            before = (dict(schemas), dict(out.connections), len(out.messages))
            try:
                if not handle(op, body, False):
                    ended = True
                    break
            except _Short:
                schemas.clear()
                schemas.update(before[0])
                out.connections.clear()
                out.connections.update(before[1])
                del out.messages[before[2]:]
                raise
    except _Short:
        out.truncated = (f'the file ends in a record cut short at byte {buf.pos} of '
                         f'{len(data)} (what follows the last complete chunk is lost)')
    else:
        if not ended:
            out.truncated = 'the file ends after a complete record, without its summary'
    return out


def _read_indexed_chunks(out: Recovered, data: memoryview, chunks: list[tuple[int, int]],
                         handle, schemas: dict) -> None:
    """Every chunk of ``chunks`` that reads whole; a damaged one is skipped (what it added
    undone) and named in ``out.damaged``. A chunk's channels may be defined in an earlier
    chunk: a damaged defining chunk also costs the messages of its channels."""
    for offset, length in sorted(chunks):
        before = (dict(schemas), dict(out.connections), dict(out.qos), len(out.messages))
        try:
            if not (8 <= offset and offset + length <= len(data)):
                raise _Short()
            records = list(_records(_Buf(data[offset:offset + length])))
            if len(records) != 1 or records[0][0] != _OP_CHUNK:
                raise _Short()
            handle(_OP_CHUNK, records[0][1], False)
        except (_Short, DatasetError, UnicodeDecodeError) as err:
            schemas.clear()
            schemas.update(before[0])
            out.connections.clear()
            out.connections.update(before[1])
            out.qos.clear()
            out.qos.update(before[2])
            del out.messages[before[3]:]
            why = str(err) if isinstance(err, DatasetError) else 'its records do not parse'
            out.damaged.append(f'the chunk at byte {offset} ({length} bytes): {why}')


def _read_sqlite(path: Path) -> Recovered:
    out = Recovered('sqlite3', path)
    with tempfile.TemporaryDirectory(prefix='cf_reindex_') as tmp:
        copy = Path(tmp) / path.name
        shutil.copy2(path, copy)
        for suffix in ('-journal', '-wal'):
            side = path.with_name(path.name + suffix)
            if side.exists():
                shutil.copy2(side, copy.with_name(copy.name + suffix))
        try:
            conn = sqlite3.connect(copy)
            try:
                has_defs = conn.execute("SELECT name FROM sqlite_master WHERE type='table' "
                                        "AND name='message_definitions'").fetchone()
                defs = dict(conn.execute('SELECT topic_type, encoded_message_definition '
                                         'FROM message_definitions').fetchall()
                            ) if has_defs else {}
                columns = {row[1] for row in conn.execute('PRAGMA table_info(topics)')}
                qos_column = 'offered_qos_profiles' if 'offered_qos_profiles' in columns \
                    else "''"
                for cid, topic, msgtype, qos in conn.execute(
                        f'SELECT id, name, type, {qos_column} FROM topics'):
                    out.connections[int(cid)] = (topic, msgtype, defs.get(msgtype, ''))
                    out.qos[int(cid)] = _parse_qos_text(qos)
                out.messages = [(int(t), int(c), bytes(d)) for t, c, d in conn.execute(
                    'SELECT timestamp, topic_id, data FROM messages ORDER BY id')]
            finally:
                conn.close()
        except sqlite3.DatabaseError as err:
            raise DatasetError(f'{path}: cannot read the sqlite3 database: {err}') from err
    return out


def _parse_qos_text(text) -> list:
    """QoS profiles from their serialised text ([] when empty or unreadable)."""
    from rosbags.rosbag2.metadata import parse_qos

    if not isinstance(text, str) or not text.strip():
        return []
    try:
        return parse_qos(text)
    except Exception:  # noqa: BLE001 - a damaged QoS text costs the QoS, not the messages
        return []


def check_no_live_writer(storage: Path) -> None:
    """DatasetError when a live process still writes the bag of ``storage``: a BagWriter
    holds a lock on the bag's reserve file (``outputs.SPACE_RESERVE``) while it writes, which
    the system releases when the writer ends, however it ends."""
    reserve = storage.parent / SPACE_RESERVE
    try:
        fd = os.open(reserve, os.O_RDONLY | os.O_NONBLOCK)
    except OSError:
        return                  # no reserve: a finished bag, or another writer's
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).split(b'\0', 1)[0].decode('ascii', 'replace').strip()
            who = f' (process {pid})' if pid.isdigit() else ''
            raise DatasetError(
                f'{storage.parent} is being written by a live process{who}: reindex rebuilds '
                'a bag whose writer has ended; stop the writer (it then closes the bag '
                'itself) or wait for it') from None
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def storage_file(bag: Path) -> Path:
    """The one storage file (.mcap or .db3) of a bag directory, its ``.partial`` folder, or
    the file itself."""
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise DatasetError(f'{bag} does not exist')
    found = sorted(p for p in bag.rglob('*') if p.suffix in ('.mcap', '.db3') and p.is_file())
    if not found:
        raise DatasetError(f'{bag} holds no .mcap or .db3 storage file: nothing to reindex')
    if len(found) > 1:
        raise DatasetError(f'{bag} holds several storage files '
                           f'({", ".join(str(p.relative_to(bag)) for p in found)}): '
                           'give the one to rebuild')
    return found[0]


def recover(bag: Path) -> Recovered:
    """Every complete message of the storage file of ``bag`` (see the module docstring)."""
    path = storage_file(Path(bag))
    return _read_mcap(path) if path.suffix == '.mcap' else _read_sqlite(path)


def default_output(bag: Path) -> Path:
    """``<out>`` for ``<out>.partial`` (or a path inside it), else ``<bag>_reindexed``."""
    bag = Path(bag)
    for candidate in (bag, *bag.parents):
        if candidate.name.endswith('.partial'):
            return candidate.with_name(candidate.name[:-len('.partial')])
    base = bag.parent if bag.is_file() else bag
    return base.with_name(base.name + '_reindexed')


def _register(typestore, msgtype: str, msgdef: str):
    """A typestore that knows ``msgtype`` (the Jazzy store, or one extended by the bag's own
    definition)."""
    if msgtype in typestore.types:
        return typestore
    if not msgdef:
        raise DatasetError(f'message type {msgtype} is neither a ROS 2 Jazzy type nor defined '
                           'in the bag: cannot rebuild its connection')
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    # rosbag2 concatenates the definitions of nested types after '=====' lines ("MSG: name").
    blocks = msgdef.split('=' * 80 + '\n')
    types.update(get_types_from_msg(blocks[0], msgtype))
    for block in blocks[1:]:
        head, _, body = block.partition('\n')
        if head.startswith('MSG: '):
            name = head[5:].strip()
            if '/msg/' not in name:
                name = name.replace('/', '/msg/', 1)
            types.update(get_types_from_msg(body, name))
    store.register(types)
    return store


def reindex(bag: Path, output: Path | None = None, storage: str | None = None
            ) -> tuple[Path, Recovered]:
    """Write what :func:`recover` finds in ``bag`` as a finished bag at ``output``.

    Returns (output path, what was recovered). The input is left as it is.
    """
    bag = Path(bag)
    check_no_live_writer(storage_file(bag))
    found = recover(bag)
    if not found.messages:
        why = f': {found.truncated}' if found.truncated else ''
        raise DatasetError(f'{found.source} holds no complete message{why}')
    output = Path(output) if output is not None else default_output(bag)
    if os.path.lexists(output):
        raise DatasetError(f'{output} exists: choose another --output or remove it')
    check_output_path(output, [bag], '--output')
    staging = output.with_name(output.name + '.reindexing')
    if os.path.lexists(staging):
        raise DatasetError(f'{staging} is left from a reindex that was stopped: it holds only '
                           f'a copy of what reindex read, never the input; delete it '
                           f'(rm -r {staging}) and run again')
    writer = BagWriter(output, storage=storage or found.storage, staging=staging)
    try:
        store = TYPESTORE
        for cid, (topic, msgtype, msgdef) in sorted(found.connections.items()):
            store = _register(store, msgtype, msgdef)
            writer.connection(topic, msgtype, qos=found.qos.get(cid, []), typestore=store)
        topics = {cid: (topic, msgtype) for cid, (topic, msgtype, _) in found.connections.items()}
        for log_time, cid, data in sorted(found.messages, key=lambda m: m[0]):
            topic, msgtype = topics[cid]
            writer.write(topic, msgtype, log_time, data)
        writer.close()
    except BaseException:
        if writer.failure is None:
            writer.abort()
        raise
    return output, found
