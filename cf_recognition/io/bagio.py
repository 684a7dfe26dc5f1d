"""Write rosbag2 recordings of FRI-like streams with ``rosbags`` (no rclpy, no ``ros2 bag``).

Used by the simulator's headless recording, by the recorder node (which hands over the CDR
bytes rclpy already serialised) and by tests that need small real bags.

A bag is written into ``<path>.partial/<name>`` and moved to ``<path>`` when it is closed, so a
crashed run never leaves something that looks like a finished recording (and the storage file
inside is named after the final bag, as ``ros2 bag`` names it).

Crash safety: rosbags writes an mcap chunk only once it holds 1 MiB and an sqlite3 bag commits
only when it is closed, so a killed writer used to leave nothing readable. ``BagWriter`` hands
rosbags storage classes that can be flushed (:class:`_FlushingMcapWriter` closes the open
chunk, :class:`_CommittingSqlite3Writer` commits) and flushes whenever the unflushed messages
span ``flush_period_s`` of log time, or when :meth:`BagWriter.flush` is called (the recorder
calls it on a timer, so a stream that stops is flushed too). Whatever was flushed survives a
SIGKILL; ``cf-recognition reindex`` (:mod:`cf_recognition.io.reindex`) turns the storage file
left in ``<path>.partial/`` into a finished bag.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import sqlite3
from collections.abc import Sequence
from io import BytesIO
from pathlib import Path

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapWriter, write_record, write_string, write_uint32
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore

from cf_recognition.errors import DatasetError
from cf_recognition.io.cdr import split_ns
from cf_recognition.io.outputs import (
    SPACE_RESERVE,
    check_leftover_partial,
    check_name_length,
    check_output_path,
    check_replaceable,
    os_error_reason,
    remove_bag,
)
from cf_recognition.names import (
    BAG_FIXTURE_TOPIC,
    BAG_LABEL_TOPIC,
    BAG_POSE_TOPIC,
    BAG_WRENCH_TOPIC,
    POSE_FRAME,
    WRENCH_FRAME,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
LABEL_TYPE = 'std_msgs/msg/String'

#: default topic names as they appear in a bag (fully qualified, like ``ros2 bag record``)
WRENCH_TOPIC = BAG_WRENCH_TOPIC
POSE_TOPIC = BAG_POSE_TOPIC
LABEL_TOPIC = BAG_LABEL_TOPIC
#: the stand's pose in the base frame (geometry_msgs/PoseStamped), written when it is known
FIXTURE_TOPIC = BAG_FIXTURE_TOPIC
#: the simulator's ground truth of WRENCH_TOPIC (WrenchStamped, tool frame)
TRUE_WRENCH_TOPIC = '/sim/true_wrench'

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: the storage file's suffix per storage
STORAGE_SUFFIXES = {'mcap': 'mcap', 'sqlite3': 'db3'}


def offered_qos(transient_local: bool = False, depth: int = 10, reliable: bool = True) -> Qos:
    """A keep-last QoS profile as rosbag2 records it (``offered_qos_profiles``)."""
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


#: how a latched topic (the stand's pose) is offered: one message kept for late subscribers
LATCHED_QOS = (offered_qos(transient_local=True, depth=1),)

#: default longest span of log time held in memory before it is written out (s)
FLUSH_PERIOD_S = 0.5

#: bytes of the file of zeros (outputs.SPACE_RESERVE) kept in a bag being written and
#: deleted when it is closed: the room its end and metadata.yaml need even when the disk
#: fills up while it records
SPACE_RESERVE_BYTES = 64 * 1024

_Time = TYPESTORE.types['builtin_interfaces/msg/Time']
_Header = TYPESTORE.types['std_msgs/msg/Header']
_Vector3 = TYPESTORE.types['geometry_msgs/msg/Vector3']
_Wrench = TYPESTORE.types['geometry_msgs/msg/Wrench']
_WrenchStamped = TYPESTORE.types[WRENCH_TYPE]
_Point = TYPESTORE.types['geometry_msgs/msg/Point']
_Quaternion = TYPESTORE.types['geometry_msgs/msg/Quaternion']
_Pose = TYPESTORE.types['geometry_msgs/msg/Pose']
_PoseStamped = TYPESTORE.types[POSE_TYPE]
_String = TYPESTORE.types[LABEL_TYPE]


def _header(stamp_ns: int, frame_id: str):
    sec, nanosec = split_ns(stamp_ns)
    return _Header(stamp=_Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def wrench_cdr(stamp_ns: int, wrench: Sequence[float], frame_id: str = WRENCH_FRAME) -> bytes:
    """CDR bytes of a WrenchStamped; ``wrench`` is (fx, fy, fz, tx, ty, tz) in N and N m."""
    f = [float(v) for v in wrench]
    msg = _WrenchStamped(header=_header(stamp_ns, frame_id),
                         wrench=_Wrench(force=_Vector3(x=f[0], y=f[1], z=f[2]),
                                        torque=_Vector3(x=f[3], y=f[4], z=f[5])))
    return bytes(TYPESTORE.serialize_cdr(msg, WRENCH_TYPE))


def pose_cdr(stamp_ns: int, position: Sequence[float], quaternion_xyzw: Sequence[float],
             frame_id: str = POSE_FRAME) -> bytes:
    """CDR bytes of a PoseStamped; position in m, quaternion as (x, y, z, w)."""
    p = [float(v) for v in position]
    q = [float(v) for v in quaternion_xyzw]
    msg = _PoseStamped(header=_header(stamp_ns, frame_id),
                       pose=_Pose(position=_Point(x=p[0], y=p[1], z=p[2]),
                                  orientation=_Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
    return bytes(TYPESTORE.serialize_cdr(msg, POSE_TYPE))


def label_cdr(label: str) -> bytes:
    """CDR bytes of a std_msgs/String holding a contact-formation label."""
    return bytes(TYPESTORE.serialize_cdr(_String(data=str(label)), LABEL_TYPE))


def ros_distro() -> str:
    """The ROS distribution a bag's metadata names: ``ROS_DISTRO`` of the environment (set
    by a sourced ROS 2), else the one the embedded default installs."""
    return os.environ.get('ROS_DISTRO', '').strip() or 'jazzy'


def _with_distro(metadata: str) -> str:
    """rosbags' serialised metadata with the ROS distribution instead of 'rosbags'."""
    return metadata.replace('ros_distro: rosbags', f'ros_distro: {ros_distro()}')


#: an mcap's end without a summary: DataEnd (crc 0), Footer (no summary: readers scan the
#: file), the magic. What a recording stopped by a failed write is finished with.
_MCAP_END = (b'\x0f' + (4).to_bytes(8, 'little') + b'\0' * 4
             + b'\x02' + (20).to_bytes(8, 'little') + b'\0' * 20 + b'\x89MCAP0\r\n')


def _mcap_metadata_record(metadata: str) -> bytes:
    """The mcap Metadata record 'rosbag2' rosbag2 (and rosbags) end a bag's data with: its
    ``serialized_metadata`` (the storage's copy of the bag's metadata)."""
    entries = BytesIO()
    write_string(entries, 'serialized_metadata')
    write_string(entries, metadata)
    rec = BytesIO()
    write_string(rec, 'rosbag2')
    write_uint32(rec, entries.tell())
    rec.write(entries.getbuffer())
    out = BytesIO()
    write_record(out, 0x0C, rec)
    return out.getvalue()


class _FlushingMcapWriter(McapWriter):
    """rosbags' mcap storage whose open chunk can be written out at any time.

    A chunk is a self-contained record (its schemas, channels and messages): a reader that
    scans the file recovers every chunk written before a crash. ``fsync`` after each chunk
    keeps them through a power cut as well as a killed process. ``flushed_bytes`` is the
    length of the file known to be on disk (what :meth:`finish_flushed` keeps).
    """

    def __init__(self, path: Path, compression) -> None:
        super().__init__(path, compression)
        self.bio.flush()
        self.flushed_bytes = self.bio.tell()

    def has_unflushed(self) -> bool:
        return bool(self.chunk.msgs)

    def unflushed_since_ns(self) -> int | None:
        return self.chunk.message_start_time if self.chunk.msgs else None

    def flush(self) -> None:
        # Schemas and channels without a message yet wait for the chunk of their first one.
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()
        os.fsync(self.bio.fileno())
        self.flushed_bytes = self.bio.tell()

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_distro(metadata))

    def finish_flushed(self, version: int, metadata: str) -> bool:
        """After a failed write: cut the file back to what was flushed and end it there with
        rosbag2's metadata record of what it holds (``metadata``: the flushed messages'; readers
        scan a file without summary); True when the end could be written. When there is no
        room for the record, the file ends without one (no embedded copy rather than one that
        does not match). The buffered rest is dropped, never written after the end."""
        _ = version
        fd = self.bio.fileno()
        ended = False
        for end in (_mcap_metadata_record(_with_distro(metadata)) + _MCAP_END, _MCAP_END):
            try:
                os.ftruncate(fd, self.flushed_bytes)
                os.pwrite(fd, end, self.flushed_bytes)
                os.fsync(fd)
                ended = True
                break
            except OSError:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, self.flushed_bytes)
        os.close(fd)               # the buffer's flush in close() then fails: nothing after
        with contextlib.suppress(OSError, ValueError):
            self.bio.close()
        return ended


class _CommittingSqlite3Writer(Sqlite3Writer):
    """rosbags' sqlite3 storage committing on :meth:`flush` (it commits only at close)."""

    def __init__(self, path: Path, compression) -> None:
        super().__init__(path, compression)
        self._since_ns: int | None = None

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_distro(metadata))

    def finish_flushed(self, version: int, metadata: str) -> bool:
        """After a failed write: roll back what was not committed (the database then holds
        exactly the flushed messages), store ``metadata`` (theirs) in its ``metadata`` table as
        rosbag2 does at close, and close it; True when it closed cleanly. When there is no room
        for the row it is rolled back too (no embedded copy rather than one that does not
        match)."""
        try:
            self.conn.rollback()
            try:
                self.cursor.execute(
                    'INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)',
                    (version, _with_distro(metadata)))
                self.conn.commit()
            except sqlite3.Error:
                self.conn.rollback()
            self.conn.close()
            return True
        except sqlite3.Error:
            with contextlib.suppress(sqlite3.Error):
                self.conn.close()
            return False

    def write(self, connection, timestamp: int, data: bytes | memoryview) -> None:
        super().write(connection, timestamp, data)
        if self._since_ns is None:
            self._since_ns = timestamp

    def has_unflushed(self) -> bool:
        return self._since_ns is not None

    def unflushed_since_ns(self) -> int | None:
        return self._since_ns

    def flush(self) -> None:
        self.conn.commit()
        self._since_ns = None


class _FlushableWriter(Writer):
    """rosbags' ``Writer`` with the flushable storages (its ``STORAGE_PLUGINS`` hook), whose
    metadata names the ROS distribution (:func:`ros_distro`) as rosbag2's does."""

    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _CommittingSqlite3Writer,
                       StoragePlugin.MCAP: _FlushingMcapWriter}

    def close(self) -> None:
        super().close()
        text = self.metapath.read_text(encoding='utf-8')
        tmp = self.metapath.with_suffix('.yaml.tmp')
        tmp.write_text(_with_distro(text), encoding='utf-8')
        tmp.replace(self.metapath)

    def flushed_metadata(self, counts: dict[int, int], start_ns: int, end_ns: int
                         ) -> tuple[str, str]:
        """metadata.yaml text of the messages ``counts`` (connection id -> count) spanning
        ``start_ns``..``end_ns`` (what a recording stopped by a failed write holds), and the
        storage's copy of it (the same mapping without its ``rosbag2_bagfile_information``
        key, as rosbag2 embeds it in the storage file)."""
        import yaml

        storage = self.storage
        assert storage is not None
        total = sum(counts.values())
        duration = max(0, end_ns - start_ns) if total else 0
        start = start_ns if total else 0
        name = storage.path.name
        info = {
            'version': self.version,
            'storage_identifier': self.storage_plugin.name.lower(),
            'relative_file_paths': [name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': total,
            'topics_with_message_count': [
                {'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                    'serialization_format': c.ext.serialization_format,
                                    'offered_qos_profiles': dump_qos_v9(
                                        c.ext.offered_qos_profiles),
                                    'type_description_hash': c.digest},
                 'message_count': counts.get(c.id, 0)}
                for c in self.connections],
            'compression_format': '', 'compression_mode': '',
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': total}],
            'custom_data': None,
            'ros_distro': ros_distro(),
        }
        return (yaml.safe_dump({'rosbag2_bagfile_information': info}, default_flow_style=False),
                yaml.safe_dump(info, default_flow_style=False).strip())


class BagWriter:
    """A rosbag2 being written; use as a context manager.

    ``write(topic, msgtype, log_time_ns, cdr)`` stores already serialised messages;
    ``write_fri_sample`` stores one FRI-like sample (label first, then wrench and pose, all
    with log time = the sample's stamp, so a reader's zero-order hold on log time gives each
    sample its own label).

    Messages are written out (and fsync'ed) whenever the unflushed ones span
    ``flush_period_s`` of log time, and on :meth:`flush`. A write that fails (a full disk, an
    I/O error) raises one DatasetError saying what of the bag is safe; the writer then refuses
    further writes and :meth:`close` leaves ``<path>.partial/`` for ``cf-recognition reindex``.
    ``flushed`` counts the messages known to be on disk. ``staging`` replaces the
    ``<path>.partial`` folder (``reindex`` uses it: its input may be that folder).
    An existing staging folder is refused unless ``overwrite``: it may hold a crashed recording.
    """

    def __init__(self, path: str | Path, storage: str = 'mcap', overwrite: bool = False,
                 flush_period_s: float = FLUSH_PERIOD_S, staging: str | Path | None = None):
        if storage not in STORAGES:
            raise DatasetError(f'unknown bag storage {storage!r}: use one of {sorted(STORAGES)}')
        if not flush_period_s > 0:
            raise DatasetError(f'flush_period_s must be > 0, got {flush_period_s}')
        self.flush_period_ns = int(round(flush_period_s * 1e9))
        self.path = Path(path)
        #: folder holding the bag while it is written (removed when the bag is closed)
        self.partial_root = (Path(staging) if staging is not None
                             else self.path.with_name(self.path.name + '.partial'))
        self.partial = self.partial_root / self.path.name
        # the longest names written: the staging folder and the storage file's journal
        check_name_length(self.path, 'the bag', max(
            len(os.fsencode(self.partial_root.name)) - len(os.fsencode(self.path.name)),
            len(f'.{STORAGE_SUFFIXES[storage]}-journal')))
        check_output_path(self.path, [])      # never inside another recording
        check_replaceable(self.path, overwrite)
        #: True when --overwrite discarded an unfinished recording left at partial_root
        self.discarded_partial = check_leftover_partial(self.partial_root, self.path.name,
                                                        overwrite)
        try:
            self.partial_root.mkdir(parents=True)
        except OSError as err:
            raise DatasetError(f'cannot create the bag {self.path}: cannot create '
                               f'{self.partial_root}: {os_error_reason(err)}') from err
        self._writer = _FlushableWriter(self.partial, version=9,
                                        storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except (OSError, sqlite3.Error) as err:
            shutil.rmtree(self.partial_root, ignore_errors=True)
            reason = os_error_reason(err) if isinstance(err, OSError) else str(err)
            raise DatasetError(f'cannot create the bag {self.path}: {reason}') from err
        self._storage = self._writer.storage
        self._reserve = self.partial / SPACE_RESERVE
        # The reserve also says the bag is being written: it holds the writer's pid and a
        # lock the system drops when the writer ends, however it ends (reindex looks).
        self._reserve_fd: int | None = None
        try:
            self._reserve_fd = os.open(self._reserve, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            fcntl.flock(self._reserve_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            head = str(os.getpid()).encode()
            os.write(self._reserve_fd, head + b'\0' * (SPACE_RESERVE_BYTES - len(head)))
            os.fsync(self._reserve_fd)
        except OSError as err:
            if self._reserve_fd is not None:
                os.close(self._reserve_fd)
                self._reserve_fd = None
            self._writer.abort()
            shutil.rmtree(self.partial_root, ignore_errors=True)
            raise DatasetError(f'cannot create the bag {self.path}: '
                               f'{os_error_reason(err)}') from err
        self._flushed_counts: dict[int, int] = {}
        self._flushed_span = (0, 0)
        self._connections: dict[str, object] = {}
        self._overwrite = overwrite
        self.counts: dict[str, int] = {}
        self.written = 0
        self.flushed = 0
        #: the DatasetError of the first failed write (the writer is dead after it)
        self.failure: DatasetError | None = None
        self.failure_reason = ''
        #: after a failed write: whether the flushed messages were kept as a readable bag
        self.finished_partial = False
        self.closed = False

    def connection(self, topic: str, msgtype: str, qos: Sequence[Qos] = (),
                   typestore=TYPESTORE):
        """The topic's connection, added on first use with the QoS profiles its publishers
        offer (``offered_qos_profiles``: what a player offers it with again) and its type from
        ``typestore``."""
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=typestore,
                                               offered_qos_profiles=list(qos))
            self._connections[topic] = conn
            self.counts[topic] = 0
        return conn

    def write(self, topic: str, msgtype: str, log_time_ns: int, cdr: bytes | memoryview,
              qos: Sequence[Qos] = ()) -> None:
        if self.failure is not None:
            raise self.failure
        log_time_ns = int(log_time_ns)
        since_ns = self._storage.unflushed_since_ns()
        with self._io_errors():
            self._writer.write(self.connection(topic, msgtype, qos), log_time_ns, cdr)
        self.counts[topic] += 1
        self.written += 1
        if since_ns is not None and log_time_ns - since_ns >= self.flush_period_ns:
            self.flush()

    def flush(self) -> None:
        """Write out (and fsync) every message written so far."""
        if self.failure is not None:
            raise self.failure
        if self.closed or not self._storage.has_unflushed():
            return
        with self._io_errors():
            self._storage.flush()
        self.flushed = self.written
        self._flushed_counts = dict(self._writer.counts)
        self._flushed_span = (self._writer.min_timestamp, self._writer.max_timestamp)

    @contextlib.contextmanager
    def _io_errors(self):
        """Turn an OSError of the storage into the writer's one DatasetError (kept as failure)."""
        try:
            yield
        except (OSError, sqlite3.Error) as err:
            # sqlite3 says 'database or disk is full' as an OperationalError
            full = (isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)) \
                or 'full' in str(err)
            self.failure_reason = 'the disk is full' if full else (
                f'write failed: {os_error_reason(err)}' if isinstance(err, OSError)
                else f'write failed: {err}')
            self.failure = DatasetError(
                f'cannot write {self.partial}: {self.failure_reason}; recording stopped. The '
                f'{self.flushed} message(s) flushed before stay in {self.partial_root}: '
                f'`cf-recognition reindex {self.partial_root}` makes them a readable bag')
            raise self.failure from err

    def _finish_failed(self) -> None:
        """After a failed write: keep exactly the flushed messages, readable, in
        ``<path>.partial/`` with a metadata.yaml that lists them; the failure's message says
        what was kept (or, when even that could not be written, how to recover it)."""
        self._release_reserve()
        start_ns, end_ns = self._flushed_span
        text, embedded = self._writer.flushed_metadata(self._flushed_counts, start_ns, end_ns)
        ended = self._storage.finish_flushed(self._writer.version, embedded)
        written = False
        if ended:
            try:
                tmp = self.partial / 'metadata.yaml.tmp'
                tmp.write_text(text, encoding='utf-8')
                tmp.replace(self.partial / 'metadata.yaml')
                written = True
            except OSError:
                with contextlib.suppress(OSError):
                    (self.partial / 'metadata.yaml.tmp').unlink()
        self._writer.storage = None
        lost = self.written - self.flushed
        if written:
            text = (f'cannot write {self.partial}: {self.failure_reason}; recording stopped. '
                    f'The {self.flushed} message(s) flushed before are kept as a readable, '
                    f'incomplete bag in {self.partial} ({lost} not yet flushed were lost); '
                    'its metadata.yaml lists them')
        else:
            text = (f'cannot write {self.partial}: {self.failure_reason}; recording stopped. '
                    f'The {self.flushed} message(s) flushed before stay in '
                    f'{self.partial_root} (no room for its metadata): free space, then '
                    f'`cf-recognition reindex {self.partial_root}` makes them a readable bag')
        self.finished_partial = written
        assert self.failure is not None
        self.failure.args = (text,)      # the error already raised says what was kept

    def _release_reserve(self) -> None:
        with contextlib.suppress(OSError):
            self._reserve.unlink()
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)
            self._reserve_fd = None

    def write_fri_sample(self, stamp_ns: int, wrench: Sequence[float], position: Sequence[float],
                         quaternion_xyzw: Sequence[float], label: str | None = None, *,
                         wrench_topic: str = WRENCH_TOPIC, pose_topic: str = POSE_TOPIC,
                         label_topic: str = LABEL_TOPIC, wrench_frame: str = WRENCH_FRAME,
                         pose_frame: str = POSE_FRAME) -> None:
        """One sample: label (if given), wrench (skipped when None) and pose, one stamp."""
        if label is not None:
            self.write(label_topic, LABEL_TYPE, stamp_ns, label_cdr(label))
        if wrench is not None:
            self.write(wrench_topic, WRENCH_TYPE, stamp_ns,
                       wrench_cdr(stamp_ns, wrench, wrench_frame))
        self.write(pose_topic, POSE_TYPE, stamp_ns,
                   pose_cdr(stamp_ns, position, quaternion_xyzw, pose_frame))

    def close(self) -> Path:
        """Finish the bag and move it to its final name; returns that path.

        After a failed write this raises that failure again and leaves ``<path>.partial/``
        as it is (the bag so far, for ``cf-recognition reindex``).
        """
        if self.closed:
            if self.failure is not None:
                raise self.failure
            return self.path
        if self.failure is not None:
            self.closed = True
            self._finish_failed()
            raise self.failure
        self._release_reserve()
        with self._io_errors():
            self._writer.close()
        self.closed = True
        if os.path.lexists(self.path) and self._overwrite:
            remove_bag(self.path)      # only a rosbag2 directory: checked again now
        try:
            self.partial.rename(self.path)
        except OSError as err:
            raise DatasetError(f'the recording is finished and readable in {self.partial}, but '
                               f'cannot become {self.path}: {os_error_reason(err)}'
                               + (' (something created it while recording)'
                                  if os.path.lexists(self.path) else '')
                               + '; move it there yourself') from err
        self.partial_root.rmdir()
        return self.path

    def close_partial(self) -> Path:
        """Finish the bag but leave it where it is, ``<path>.partial/<name>`` (a run stopped
        before its end: readable, and never mistaken for a finished recording); returns it."""
        if not self.closed:
            self._release_reserve()
            self._writer.close()
            self.closed = True
        return self.partial

    def abort(self) -> None:
        """Drop the partial bag (after an error nothing half-written is left behind)."""
        if not self.closed:
            self._release_reserve()
            try:
                self._writer.close()
            finally:
                self.closed = True
                shutil.rmtree(self.partial_root, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None or exc_type is KeyboardInterrupt:
            # An interrupted recording keeps what it has: close it so it stays readable.
            self.close()
        elif self.failure is not None:
            # A failed write: keep the bag so far (readable when there is room for it)
            if not self.closed:
                self.closed = True
                self._finish_failed()
        else:
            self.abort()
