"""Reading rosbag2 recordings: the one way a bag is opened, and its wrench/pose/label streams.

:func:`open_bag` checks that the path is a finished recording, opens it with rosbags'
``AnyReader`` and the Jazzy typestore, and turns every error a corrupt or truncated bag can
raise while it is read into one :class:`~cf_recognition.errors.DatasetError` that names the
bag and says what to do. :func:`read_streams` finds the wrench, pose, label and fixture topics
(by name, or by type when only one topic has it) and returns their raw streams
(``BagStreams``) for the dataset loader to pair and label.
"""
from __future__ import annotations

import contextlib
import os
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.highlevel.anyreader import AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.serde import SerdeError

from cf_recognition.core.bounded import regular_file_size
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.schema import Field, Mapping, check
from cf_recognition.errors import DatasetError, FeatureError
from cf_recognition.io import safe_yaml
from cf_recognition.io.bagio import (
    FIXTURE_TOPIC,
    LABEL_TOPIC,
    LABEL_TYPE,
    POSE_FRAME,
    POSE_TOPIC,
    POSE_TYPE,
    TYPESTORE,
    WRENCH_TOPIC,
    WRENCH_TYPE,
)
from cf_recognition.io.cdr import decode_stamped, stamp_ns
from cf_recognition.io.progress import ProgressCallback

__all__ = ['BAG_READ_ERRORS', 'BagStreams', 'open_bag', 'read_streams', 'topics_listing']

from rosbags.rosbag2 import reader as _rosbag2_reader

#: what rosbags' zstd module (Python 3.14's, or its backport) raises on data that is not zstd
ZstdError = getattr(getattr(_rosbag2_reader, 'zstd', None), 'ZstdError', ValueError)

#: exceptions rosbags, sqlite3 and the CDR decoders raise on a corrupt or truncated recording
#: (TypeError/AttributeError: values of a metadata.yaml the schema below lets through that
#: rosbags still cannot use; OverflowError: a record length of 2^64 in a damaged mcap chunk)
BAG_READ_ERRORS = (AnyReaderError, ReaderError, SerdeError, sqlite3.DatabaseError, OSError,
                   struct.error, UnicodeDecodeError, EOFError, IndexError, ValueError, KeyError,
                   TypeError, AttributeError, OverflowError, ZstdError)

#: a bag's metadata.yaml is small text; a storage file is read message by message, so only
#: its kind matters, not its size
MAX_BAG_METADATA_BYTES = 16 * 1024 * 1024
MAX_STORAGE_BYTES = 1 << 50

#: what rosbags reads of a bag's metadata.yaml, with types (open: other keys are rosbags');
#: checked before rosbags parses it, so a wrong type is a named error, not a TypeError there
_NANOSECONDS = Field('int', low=0)
_DURATION = Field('mapping', keys=Mapping({'nanoseconds': _NANOSECONDS}, open=True))
_START = Field('mapping', keys=Mapping({'nanoseconds_since_epoch': _NANOSECONDS}, open=True))
BAG_METADATA_SCHEMA = Mapping({
    'rosbag2_bagfile_information': Field('mapping', keys=Mapping({
        'version': Field('int', low=1),
        'storage_identifier': Field('str'),
        'relative_file_paths': Field('list', items=Field('str')),
        'duration': _DURATION,
        'starting_time': _START,
        'message_count': _NANOSECONDS,
        'compression_format': Field('str', nullable=True),
        'compression_mode': Field('str', nullable=True),
        'topics_with_message_count': Field('list', items=Field('mapping', keys=Mapping({
            'message_count': _NANOSECONDS,
            'topic_metadata': Field('mapping', keys=Mapping({
                'name': Field('str'), 'type': Field('str'),
                'serialization_format': Field('str')}, open=True)),
        }, open=True))),
        'files': Field('list', nullable=True, items=Field('mapping', keys=Mapping({
            'path': Field('str'), 'message_count': _NANOSECONDS, 'duration': _DURATION,
            'starting_time': _START}, open=True))),
    }, required=('version', 'storage_identifier'), open=True)),
}, required=('rosbag2_bagfile_information',), open=True)


def check_bag_files(path: Path) -> None:
    """Before rosbags reads a bag: its metadata.yaml through the bounded YAML loader and
    BAG_METADATA_SCHEMA, and every storage file a regular file (a named pipe would block the
    reader, a device never end). DatasetError naming the problem."""
    storage_files = [path]
    if path.is_dir():
        metadata = safe_yaml.load(path / 'metadata.yaml', 'bag metadata', DatasetError,
                                  MAX_BAG_METADATA_BYTES)
        if not isinstance(metadata, dict):
            raise DatasetError(f'{path}/metadata.yaml is not a rosbag2 metadata mapping '
                               f'(got {type(metadata).__name__}): a damaged recording?')
        metadata = check(metadata, BAG_METADATA_SCHEMA, '', DatasetError,
                         where=f'{path}/metadata.yaml (a damaged recording?)')
        storage_files = [path / name for name in metadata['rosbag2_bagfile_information']
                         .get('relative_file_paths') or []]
    for storage in storage_files:
        if os.path.lexists(storage):
            regular_file_size(storage, 'bag storage file', DatasetError, MAX_STORAGE_BYTES)


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """An open ``AnyReader`` of one recording; DatasetError for anything unreadable.

    Errors of :data:`BAG_READ_ERRORS` raised inside the ``with`` block (while messages are
    read and decoded) become a DatasetError too; a DatasetError passes unchanged.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f'bag {path} does not exist: give a rosbag2 directory (e.g. one '
                           'written by `cf-recognition simulate` or the recorder)')
    if not os.access(path, os.R_OK | (os.X_OK if path.is_dir() else 0)):
        raise DatasetError(f'cannot read bag {path}: permission denied')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        hint = (' (an unfinished recording: its writer never closed it; '
                f'`cf-recognition reindex {path}` rebuilds what it wrote)') \
            if path.name.endswith('.partial') or path.parent.name.endswith('.partial') else ''
        raise DatasetError(f'{path} is not a rosbag2 recording: no metadata.yaml{hint}')
    check_bag_files(path)
    try:
        with AnyReader([path], default_typestore=TYPESTORE) as reader:
            yield reader
    except DatasetError:
        raise
    except BAG_READ_ERRORS as err:
        # one line: rosbags' messages may quote a whole message definition
        detail = ' '.join(str(err).split())
        detail = detail if len(detail) <= 300 else detail[:300] + '...'
        raise DatasetError(f'cannot read bag {path}: {detail} (corrupt or truncated recording? '
                           f'record it again or leave it out)') from err


@dataclass
class BagStreams:
    """Raw streams of one bag (arrays in read order)."""

    start_ns: int
    end_ns: int
    topics: dict[str, str]
    wrench_topic: str
    pose_topic: str
    label_topic: str | None
    wrench_stamp_ns: np.ndarray
    wrench_log_ns: np.ndarray
    wrench: np.ndarray
    pose_stamp_ns: np.ndarray
    pose_log_ns: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    label_log_ns: np.ndarray
    label_values: np.ndarray
    #: the fixture topic's messages: header stamps (m,) and poses (m, 7), m = 0 without one
    fixture_stamp_ns: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    fixture_values: np.ndarray = field(default_factory=lambda: np.empty((0, 7)))


def topics_listing(topics: dict[str, str]) -> str:
    if not topics:
        return '(the bag has no topics)'
    return ', '.join(f'{name} [{msgtype}]' for name, msgtype in sorted(topics.items()))


def _resolve_topic(topics: dict[str, str], requested: str | None, default: str, msgtype: str,
                   role: str, option: str, bag: Path, required: bool = True) -> str | None:
    """Name of the topic to read for ``role`` (wrench, pose, label); None if optional and
    absent."""
    if requested:
        candidates = [requested] if requested.startswith('/') else [requested, '/' + requested]
        for name in candidates:
            if name in topics:
                if topics[name] != msgtype:
                    raise DatasetError(f'{bag}: topic {name} is {topics[name]}, expected {msgtype} '
                                       f'for the {role}; topics there: {topics_listing(topics)}')
                return name
        raise DatasetError(f'{bag}: no {role} topic {requested!r}; topics there: '
                           f'{topics_listing(topics)} (choose one with {option})')
    if topics.get(default) == msgtype:
        return default
    of_type = sorted(name for name, t in topics.items() if t == msgtype)
    if len(of_type) == 1:
        return of_type[0]
    if not of_type:
        if not required:
            return None
        raise DatasetError(f'{bag}: no {role} topic ({msgtype}); topics there: '
                           f'{topics_listing(topics)}')
    raise DatasetError(f'{bag}: several {msgtype} topics ({", ".join(of_type)}) and none is '
                       f'{default}: choose the {role} topic with {option}')


def read_streams(path: Path, wrench_topic: str | None, pose_topic: str | None,
              label_topic: str | None, want_labels: bool,
              progress: ProgressCallback | None,
              fixture_topic: str | None = FIXTURE_TOPIC) -> BagStreams:
    with open_bag(path) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        w_name = _resolve_topic(topics, wrench_topic, WRENCH_TOPIC, WRENCH_TYPE, 'wrench',
                                '--wrench-topic', path)
        p_name = _resolve_topic(topics, pose_topic, POSE_TOPIC, POSE_TYPE, 'pose',
                                '--pose-topic', path)
        l_name = None
        if want_labels:
            l_name = _resolve_topic(topics, label_topic, LABEL_TOPIC, LABEL_TYPE, 'label',
                                    '--labels TOPIC', path, required=label_topic is not None)
        f_name = fixture_topic if topics.get(fixture_topic) == POSE_TYPE else None
        names = {w_name, p_name} | ({l_name} if l_name else set()) | (
            {f_name} if f_name else set())
        connections = [c for c in reader.connections if c.topic in names]
        fixtures = []
        total = sum(c.msgcount for c in connections)
        raws: dict[str, tuple[list, list]] = {w_name: ([], []), p_name: ([], [])}
        labels = []
        step = max(1, total // 50)
        for done, (conn, log_ns, raw) in enumerate(reader.messages(connections=connections)):
            if conn.topic == l_name:
                labels.append((log_ns, reader.deserialize(raw, conn.msgtype).data))
            elif conn.topic == f_name:
                fixtures.append(reader.deserialize(raw, conn.msgtype))
            else:
                raws[conn.topic][0].append(log_ns)
                raws[conn.topic][1].append(raw)
            if progress is not None and done % step == 0:
                progress(done, total, str(path))
        if progress is not None:
            progress(total, total, str(path))
        start_ns, end_ns = int(reader.start_time), int(reader.end_time)
        w_stamp, w_vals = _decode(reader, raws[w_name][1], WRENCH_TYPE, 6)
        p_stamp, p_vals = _decode(reader, raws[p_name][1], POSE_TYPE, 7)
    label_log = np.array([t for t, _ in labels], dtype=np.int64)
    label_values = np.array([v for _, v in labels], dtype=object)
    f_stamp, f_vals = _fixture_poses(fixtures, f_name, path)
    return BagStreams(start_ns, end_ns, topics, w_name, p_name, l_name,
                       w_stamp, np.array(raws[w_name][0], dtype=np.int64), w_vals,
                       p_stamp, np.array(raws[p_name][0], dtype=np.int64),
                       p_vals[:, :3], p_vals[:, 3:], label_log, label_values, f_stamp, f_vals)


def _fixture_poses(messages: list, topic: str | None, path: Path
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (m,) and validated poses (m, 7) of a bag's fixture-pose messages.

    Each must be in the base frame (frame id 'base' or empty) with a unit quaternion: the
    DatasetError names the message otherwise.
    """
    stamps = np.empty(len(messages), dtype=np.int64)
    values = np.empty((len(messages), 7))
    for k, msg in enumerate(messages):
        frame = msg.header.frame_id
        if frame not in ('', POSE_FRAME):
            raise DatasetError(f'{path}: fixture pose {k} on {topic} is in frame {frame!r}; it '
                               f'must be the pose of the stand in the {POSE_FRAME!r} frame')
        p, q = msg.pose.position, msg.pose.orientation
        try:
            pose = FixturePose.from_values((p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                                           f'{path}: fixture pose {k} on {topic}')
        except FeatureError as err:
            raise DatasetError(str(err)) from err
        stamps[k] = stamp_ns(msg.header.stamp)
        values[k] = pose.values
    order = np.argsort(stamps, kind='stable')
    return stamps[order], values[order]


def _decode(reader, raws: list, msgtype: str, n_floats: int) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps (n,) int64 and the float64 payload (n, n_floats) of stamped messages.

    WrenchStamped (6 floats) and PoseStamped (7 floats) are a header and float64 fields only,
    so messages of one length decode at once with numpy; anything else (frame ids of several
    lengths, big-endian CDR) goes through rosbags' deserializer one message at a time.
    """
    fast = decode_stamped(raws, n_floats)
    if fast is not None:
        return fast
    stamps = np.empty(len(raws), dtype=np.int64)
    values = np.empty((len(raws), n_floats))
    for k, raw in enumerate(raws):
        msg = reader.deserialize(raw, msgtype)
        stamps[k] = stamp_ns(msg.header.stamp)
        if n_floats == 6:
            f, t = msg.wrench.force, msg.wrench.torque
            values[k] = (f.x, f.y, f.z, t.x, t.y, t.z)
        else:
            p, q = msg.pose.position, msg.pose.orientation
            values[k] = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    return stamps, values
