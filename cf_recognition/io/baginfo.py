"""What a rosbag2 holds, as ``ros2 bag info`` tells it (rosbags, no rclpy).

``bag_info(path)`` reads the metadata (storage, files, start, end, duration) and every
message's log time once, and gives per topic its type, count, mean rate, largest gap between
consecutive messages and the QoS profiles it was recorded with.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cf_recognition.errors import DatasetError
from cf_recognition.io import safe_yaml

#: metadata.yaml files larger than this are not parsed (a real one is a few kB)
MAX_METADATA_BYTES = 4 * 1024 * 1024


@dataclass
class TopicInfo:
    """One topic of a bag. Times in s; ``rate_hz`` None with fewer than two messages."""

    name: str
    msgtype: str
    count: int
    rate_hz: float | None
    largest_gap_s: float | None
    largest_gap_at_s: float | None
    qos: list[str] = field(default_factory=list)


@dataclass
class BagInfo:
    """A bag's metadata and topics (``start_ns``/``end_ns``: log times of its messages)."""

    path: str
    storage: str
    files: list[str]
    size_bytes: int
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicInfo]

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9


def _metadata(path: Path) -> dict:
    meta = path / 'metadata.yaml'
    if not meta.is_file():
        raise DatasetError(f'{path} is not a rosbag2 recording: no metadata.yaml')
    data = safe_yaml.load(meta, 'bag metadata', DatasetError, MAX_METADATA_BYTES)
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise DatasetError(f'{meta} has no rosbag2_bagfile_information')
    return info


def _qos_text(qos) -> str:
    return (f'{qos.reliability.name.lower()} {qos.durability.name.lower()} '
            f'{qos.history.name.lower()} {qos.depth}')


def bag_info(path: str | Path) -> BagInfo:
    """Read ``path`` (a rosbag2 directory); DatasetError if it is not a readable one."""
    from cf_recognition.io.bagread import check_bag_files, open_bag
    from cf_recognition.io.outputs import os_error_reason

    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f'{path} is not a rosbag2 directory')
    try:
        if not (path / 'metadata.yaml').is_file():
            raise DatasetError(f'{path} is not a rosbag2 recording: no metadata.yaml')
        check_bag_files(path)      # the metadata's schema first: its values are used below
        meta = _metadata(path)
        files = [str(f) for f in meta.get('relative_file_paths') or []]
        size = sum((path / f).stat().st_size for f in files if (path / f).is_file())
    except OSError as err:
        raise DatasetError(f'cannot read bag {path}: {os_error_reason(err)}') from err
    with open_bag(path) as reader:
        times: dict[str, list[int]] = {c.topic: [] for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        qos: dict[str, list[str]] = {c.topic: [] for c in reader.connections}
        for conn in reader.connections:
            qos[conn.topic] += [_qos_text(q) for q in
                                getattr(conn.ext, 'offered_qos_profiles', []) or []]
        for conn, log_ns, _ in reader.messages():
            times[conn.topic].append(log_ns)
        start_ns, end_ns = int(reader.start_time), int(reader.end_time)
        count = int(reader.message_count)
    if count == 0:
        start_ns = end_ns = 0
    topics = []
    for name in sorted(times):
        t = np.sort(np.asarray(times[name], dtype=np.int64))
        rate = gap = gap_at = None
        if t.size >= 2 and t[-1] > t[0]:
            rate = (t.size - 1) / ((t[-1] - t[0]) / 1e9)
            steps = np.diff(t)
            k = int(np.argmax(steps))
            gap, gap_at = steps[k] / 1e9, (t[k] - start_ns) / 1e9
        topics.append(TopicInfo(name, types[name], int(t.size), rate, gap, gap_at, qos[name]))
    # rosbags reports end as the last log time + 1 ns (an exclusive bound): show the last one
    return BagInfo(str(path), str(meta.get('storage_identifier', '?')), files, size, start_ns,
                   max(end_ns - 1, start_ns) if count else end_ns, count, topics)
