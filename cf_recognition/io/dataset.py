"""Training and test sets from rosbag2 recordings (mcap or sqlite3), without rclpy.

``load_dataset`` reads one or more bags with rosbags' ``AnyReader`` and the Jazzy typestore,
finds the wrench (``geometry_msgs/WrenchStamped``) and pose (``geometry_msgs/PoseStamped``)
topics (by name, or by type when only one topic has that type), pairs wrench and pose samples
by their header stamps, attaches a contact-formation label to every pair and drops what cannot
be used, counting every drop in ``Dataset.report``:

- **unpaired**: a wrench without a pose within ``pair_tolerance_s`` of its stamp (or the reverse);
- **invalid**: NaN/inf anywhere or a quaternion whose norm is not 1
  (``features.valid_sample_mask``);
- **unlabelled**: before the first label message, or in a gap of the segmentation file;
- **other**: transitions between CFs, dropped unless ``keep_other=True``.

Labels come from a label topic (``std_msgs/String``) by zero-order hold on the bag's log time
(a sample takes the last label logged at or before it: the simulator logs the label first, with
the same log time as the wrench and pose of that tick) or from a segmentation file
(:mod:`cf_recognition.io.segmentation`), which is how a real robot's recording is labelled.
Reading a bag's streams is :mod:`cf_recognition.io.bagread`, pairing wrench and pose offline
:func:`cf_recognition.core.pairing.pair_by_stamp`, the progress bar
:mod:`cf_recognition.io.progress`; this module assembles the data set from them.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cf_recognition.core.features import valid_sample_mask
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.pairing import (
    DEFAULT_MAX_POSE_AGE_S,
    PAIR_EXACT,
    POSE_GAP,
    STALE_POSE,
    check_pairing,
    pair_by_stamp,
    sample_poses,
)
from cf_recognition.errors import DatasetError, FeatureError
from cf_recognition.io.bagio import FIXTURE_TOPIC, LABEL_TYPE
from cf_recognition.io.bagread import BagStreams, read_streams, topics_listing
from cf_recognition.io.progress import ProgressCallback, StderrProgress
from cf_recognition.io.segmentation import (
    SEGMENT_END_TOLERANCE_S,
    Segment,
    labels_from_segments,
    load_segmentation,
)
from cf_recognition.names import OTHER, UNKNOWN

#: label of transitions between CFs: kept in bags, left out of training by default
OTHER_LABEL = OTHER
#: longest pair tolerance or pose age accepted (s): a day, far beyond any recording's gaps
#: and well inside the int64 nanoseconds they become
MAX_SPAN_S = 86400.0


@dataclass
class Dataset:
    """Paired, labelled wrench/pose samples of one or more bags, in stamp order per bag.

    Attributes:
        wrench: (n, 6) force (N) and torque (N m), (fx, fy, fz, tx, ty, tz).
        position: (n, 3) tool position (m).
        quaternion: (n, 4) tool orientation (x, y, z, w).
        labels: (n,) str, the contact formation of each sample.
        stamps_ns: (n,) int64 header stamps of the wrench messages.
        log_times_ns: (n,) int64 bag log time of each sample (the later of wrench and pose).
        source: (n,) int index into ``paths`` of the bag each sample comes from.
        paths: the bags, in the order given.
        report: JSON-serialisable counts (see ``load_dataset``).
        fixture_position, fixture_quaternion: (n, 3) and (n, 4), the stand's pose in the base
            frame that holds for each sample (from the bag's fixture topic or the fixture
            given to ``load_dataset``), or None when the recording has none.
    """

    wrench: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    labels: np.ndarray
    stamps_ns: np.ndarray
    source: np.ndarray
    log_times_ns: np.ndarray
    paths: tuple[str, ...] = ()
    report: dict = field(default_factory=dict)
    fixture_position: np.ndarray | None = None
    fixture_quaternion: np.ndarray | None = None

    @property
    def fixture(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-sample fixture poses (positions (n, 3), quaternions (n, 4)), or None."""
        if self.fixture_position is None:
            return None
        return self.fixture_position, self.fixture_quaternion

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def features(self, extractor) -> np.ndarray:
        """The (n, 12) features of every sample with ``extractor``: a fixture-relative one
        takes each sample's fixture pose (FeatureError without any), a base-frame one ignores it."""
        fixture = self.fixture if extractor.pose_frame == 'fixture' else None
        if extractor.pose_frame == 'fixture' and fixture is None and extractor.fixture is None:
            raise FeatureError('the model is fixture-relative, but the recording has no fixture '
                               'pose (no /sim/fixture_pose topic): give it with --fixture-pose '
                               "x,y,z,qx,qy,qz,qw (or a YAML file), or 'auto' to register it")
        return extractor.transform(self.wrench, self.position, self.quaternion, fixture=fixture)

    def subset(self, mask: np.ndarray) -> Dataset:
        """The samples where ``mask`` (bool (n,) or indices) selects; the report is kept."""
        fp = None if self.fixture_position is None else self.fixture_position[mask]
        fq = None if self.fixture_quaternion is None else self.fixture_quaternion[mask]
        return Dataset(self.wrench[mask], self.position[mask], self.quaternion[mask],
                       self.labels[mask], self.stamps_ns[mask], self.source[mask],
                       self.log_times_ns[mask], self.paths, self.report, fp, fq)

    def label_counts(self) -> dict[str, int]:
        """Samples per label, labels sorted."""
        values, counts = np.unique(self.labels, return_counts=True)
        return {str(v): int(c) for v, c in zip(values, counts)}


# --------------------------------------------------------------------------- the data set

def _fixture_per_sample(streams: BagStreams, stamps_ns: np.ndarray,
                        given: FixturePose | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The fixture pose holding at each sample stamp: the bag's latest fixture pose stamped at
    or before it (a moved stand counts from its stamp on; samples before the first take the
    first), else the given one, else None."""
    n = stamps_ns.shape[0]
    if streams.fixture_values.shape[0]:
        held = np.searchsorted(streams.fixture_stamp_ns, stamps_ns, side='right') - 1
        values = streams.fixture_values[np.maximum(held, 0)]
    elif given is not None:
        values = np.tile(np.asarray(given.values), (n, 1))
    else:
        return None
    return values[:, :3], values[:, 3:]



def _segmentation_per_bag(segmentation, n_bags: int) -> list:
    """One segmentation file (or None) per bag."""
    if segmentation is None:
        return [None] * n_bags
    files = [segmentation] if isinstance(segmentation, (str, Path)) else list(segmentation)
    if len(files) != n_bags:
        raise DatasetError(f'{len(files)} segmentation file(s) for {n_bags} bag(s): their times '
                           'are seconds from one bag\'s start, so give one file per bag, in the '
                           'order of the bags')
    return files


def load_dataset(paths: str | Path | Sequence[str | Path], wrench_topic: str | None = None,
                 pose_topic: str | None = None, label_topic: str | None = None,
                 segmentation: str | Path | Sequence[str | Path] | None = None,
                 pair_tolerance_s: float = 0.001, keep_other: bool = False,
                 progress: bool | ProgressCallback = False,
                 vocabulary: Iterable[str] | None = None,
                 fixture: FixturePose | None = None,
                 fixture_topic: str = FIXTURE_TOPIC, pairing: str = PAIR_EXACT,
                 max_pose_age_s: float = DEFAULT_MAX_POSE_AGE_S) -> Dataset:
    """Read bags into one labelled data set.

    Args:
        paths: one bag or several (rosbag2 directories, or their .mcap/.db3 files).
        wrench_topic, pose_topic: topic names; None: the default name if present, else the only
            topic of the type.
        label_topic: the std_msgs/String label topic; None: the default name or the only String
            topic. Not allowed together with ``segmentation``.
        segmentation: a segmentation file per bag (one path for one bag), instead of a topic.
        pair_tolerance_s: largest wrench/pose stamp difference that still pairs (0: exact).
        pairing: ``exact`` (one-to-one by stamp), ``nearest`` or ``hold`` (every wrench takes
            the nearest pose within the tolerance, or the pose interpolated at its stamp; see
            :mod:`cf_recognition.core.pairing`). With ``exact``, a bag where more than half
            the wrench samples find no pose is an error suggesting ``hold``.
        max_pose_age_s: ``hold``: a wrench whose previous pose is older is stale, and no pose
            is interpolated across a longer gap.
        keep_other: keep samples labelled ``other`` (evaluation reports them on their own).
        progress: True for a progress bar on stderr, or a ``ProgressCallback``.
        vocabulary: known CF names; a segmentation file naming another CF is an error.
        fixture: the stand's pose for bags without a fixture topic (a bag's own topic wins).
        fixture_topic: where a bag carries the stand's pose (geometry_msgs/PoseStamped).

    Returns:
        The Dataset. ``report`` holds totals and a ``per_bag`` list, with keys ``read_wrench``,
        ``read_pose``, ``paired``, ``unpaired_wrench``, ``unpaired_pose``, ``unpaired``,
        ``invalid``, ``unlabelled``, ``other`` (found; dropped unless ``keep_other``), ``kept``,
        ``per_label`` (kept samples per label).

    Raises:
        DatasetError: unreadable/corrupt bag, missing or ambiguous topic (the message lists the
            topics there), no labels, a bad segmentation file, or no usable sample at all.
    """
    bag_paths = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not bag_paths:
        raise DatasetError('no bag given')
    if segmentation is not None and label_topic is not None:
        raise DatasetError('give either a label topic or a segmentation file, not both')
    if not 0 <= pair_tolerance_s <= MAX_SPAN_S:
        raise DatasetError(f'pair tolerance must be in [0, {MAX_SPAN_S:g}] s, got '
                           f'{pair_tolerance_s}')
    try:
        check_pairing(pairing)
    except ValueError as err:
        raise DatasetError(str(err)) from None
    if not 0 < max_pose_age_s <= MAX_SPAN_S:
        raise DatasetError(f'max pose age must be in (0, {MAX_SPAN_S:g}] s, got '
                           f'{max_pose_age_s}')
    pose_age_ns = int(round(max_pose_age_s * 1e9))
    segment_files = _segmentation_per_bag(segmentation, len(bag_paths))
    vocabulary = None if vocabulary is None else tuple(vocabulary)
    segments_per_bag = [None if f is None else load_segmentation(f, vocabulary)
                        for f in segment_files]
    callback = StderrProgress() if progress is True else (progress or None)
    tolerance_ns = int(round(pair_tolerance_s * 1e9))

    parts, per_bag = [], []
    for index, (path, segments) in enumerate(zip(bag_paths, segments_per_bag)):
        streams = read_streams(path, wrench_topic, pose_topic, label_topic, segments is None,
                            callback, fixture_topic)
        part, counts = _bag_samples(streams, path, segments, segment_files[index], tolerance_ns,
                                    keep_other, pairing, pose_age_ns)
        poses = _fixture_per_sample(streams, part['stamps_ns'], fixture)
        counts['fixture'] = ('topic' if streams.fixture_values.shape[0] else
                             'given' if poses is not None else None)
        counts['fixture_poses'] = streams.fixture_values.tolist() if \
            streams.fixture_values.shape[0] else ([fixture.values] if fixture else [])
        if poses is not None:
            part['fixture_position'], part['fixture_quaternion'] = poses
        part['source'] = np.full(part['labels'].shape[0], index, dtype=np.int64)
        parts.append(part)
        per_bag.append(counts)

    report = {key: int(sum(c[key] for c in per_bag))
              for key in ('read_wrench', 'read_pose', 'paired', 'unpaired_wrench', 'unpaired_pose',
                          'unpaired', STALE_POSE, POSE_GAP, 'invalid', 'unlabelled', 'other',
                          'kept')}
    per_label: dict[str, int] = {}
    for counts in per_bag:
        for label, n in counts['per_label'].items():
            per_label[label] = per_label.get(label, 0) + n
    report['per_label'] = dict(sorted(per_label.items()))
    report['keep_other'] = bool(keep_other)
    report['pair_tolerance_s'] = float(pair_tolerance_s)
    report['pairing'] = pairing
    report['max_pose_age_s'] = float(max_pose_age_s)
    report['per_bag'] = per_bag
    if report['kept'] == 0:
        raise DatasetError(f'no usable labelled samples in {", ".join(map(str, bag_paths))}: '
                           f'{summarise_report(report)}')
    with_fixture = [c['path'] for c in per_bag if c['fixture']]
    if with_fixture and len(with_fixture) < len(per_bag):
        missing = [c['path'] for c in per_bag if not c['fixture']]
        raise DatasetError(f'{", ".join(missing)}: no fixture pose (no {fixture_topic} topic), '
                           f'while {", ".join(with_fixture)} have one: give the stand\'s pose '
                           '(--fixture-pose) so every recording is in the fixture frame')
    report['fixture'] = bool(with_fixture)
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return Dataset(wrench=cat['wrench'], position=cat['position'], quaternion=cat['quaternion'],
                   labels=cat['labels'].astype(str), stamps_ns=cat['stamps_ns'],
                   source=cat['source'], log_times_ns=cat['log_times_ns'],
                   paths=tuple(str(p) for p in bag_paths), report=report,
                   fixture_position=cat.get('fixture_position'),
                   fixture_quaternion=cat.get('fixture_quaternion'))


def _rate_hz(stamps_ns: np.ndarray) -> float:
    span_ns = int(stamps_ns.max() - stamps_ns.min()) if stamps_ns.size > 1 else 0
    return (stamps_ns.size - 1) / (span_ns * 1e-9) if span_ns > 0 else math.nan


def _pair_streams(streams: BagStreams, path: Path, tolerance_ns: int, pairing: str,
                  pose_age_ns: int, counts: dict):
    """(wrench index, position, quaternion, pose index for log time) of the paired samples."""
    order_w = np.argsort(streams.wrench_stamp_ns, kind='stable')
    if pairing == PAIR_EXACT:
        index_w, index_p = pair_by_stamp(streams.wrench_stamp_ns[order_w],
                                         streams.pose_stamp_ns, tolerance_ns)
        index_w = order_w[index_w]
        counts.update(paired=int(index_w.size), stale_pose=0, pose_gap=0,
                      unpaired_wrench=counts['read_wrench'] - int(index_w.size),
                      unpaired_pose=counts['read_pose'] - int(index_w.size))
        if counts['read_wrench'] and counts['unpaired_wrench'] > counts['read_wrench'] // 2:
            raise DatasetError(
                f"{path}: pairing exact left {counts['unpaired_wrench']} of "
                f"{counts['read_wrench']} wrench samples without a pose within "
                f'{tolerance_ns / 1e6:g} ms of their stamp (wrench '
                f'{_rate_hz(streams.wrench_stamp_ns):.0f} Hz, pose '
                f'{_rate_hz(streams.pose_stamp_ns):.0f} Hz): streams of different rates or '
                'clocks need --pairing hold (the pose interpolated at each wrench stamp)')
        return (index_w, streams.position[index_p], streams.quaternion[index_p], index_p)
    order_p = np.argsort(streams.pose_stamp_ns, kind='stable')
    poses = np.hstack([streams.position[order_p], streams.quaternion[order_p]])
    index_w, pose, index_p, found = sample_poses(
        pairing, streams.wrench_stamp_ns[order_w], streams.pose_stamp_ns[order_p], poses,
        tolerance_ns, pose_age_ns)
    counts.update(found, paired=int(index_w.size))
    return order_w[index_w], pose[:, :3], pose[:, 3:], order_p[index_p]


def _bag_samples(streams: BagStreams, path: Path, segments: list[Segment] | None,
                 segment_file, tolerance_ns: int, keep_other: bool, pairing: str = PAIR_EXACT,
                 pose_age_ns: int = 0) -> tuple[dict, dict]:
    """Pair, validate, label and filter one bag's streams; returns (arrays, counts)."""
    counts = {'path': str(path), 'wrench_topic': streams.wrench_topic,
              'pose_topic': streams.pose_topic,
              'labels_from': (f'segmentation file {segment_file}' if segments is not None
                              else f'topic {streams.label_topic}'),
              'duration_s': (streams.end_ns - streams.start_ns) / 1e9 if streams.end_ns >
              streams.start_ns else 0.0,
              'read_wrench': int(streams.wrench.shape[0]),
              'read_pose': int(streams.position.shape[0])}
    if segments is None and streams.label_topic is None:
        raise DatasetError(
            f'{path}: no labels: the bag has no {LABEL_TYPE} label topic (topics there: '
            f'{topics_listing(streams.topics)}); give --labels TOPIC or a segmentation FILE '
            '(rows "start, end, cf" in seconds from the bag start)')
    if segments is not None:
        duration_s = counts['duration_s']
        late = [s for s in segments if s.start_s >= duration_s or
                s.end_s > duration_s + SEGMENT_END_TOLERANCE_S]
        if late:
            s = late[0]
            raise DatasetError(
                f'segmentation file {segment_file}, row {s.row}: {s.start_s:g}-{s.end_s:g} s is '
                f'outside the bag {path}, which lasts {duration_s:.3f} s (is it the file of '
                'another bag?)')

    index_w, position, quaternion, index_p = _pair_streams(streams, path, tolerance_ns,
                                                           pairing, pose_age_ns, counts)
    counts['unpaired'] = counts['unpaired_wrench'] + counts['unpaired_pose']

    wrench = streams.wrench[index_w]
    stamps_ns = streams.wrench_stamp_ns[index_w]
    log_ns = np.maximum(streams.wrench_log_ns[index_w], streams.pose_log_ns[index_p])

    valid = valid_sample_mask(wrench, position, quaternion)
    counts['invalid'] = int(np.count_nonzero(~valid))

    if segments is not None:
        labels = labels_from_segments(segments, (log_ns - streams.start_ns) / 1e9)
    else:
        order_l = np.argsort(streams.label_log_ns, kind='stable')
        label_log = streams.label_log_ns[order_l]
        values = np.append(streams.label_values[order_l], None)
        held = np.searchsorted(label_log, log_ns, side='right') - 1
        labels = values[np.where(held >= 0, held, label_log.size)]
        labels[labels == ''] = None
    labelled = valid & (labels != None)  # noqa: E711 (element-wise comparison of an object array)
    counts['unlabelled'] = int(np.count_nonzero(valid & ~labelled))
    is_other = labelled & (labels == OTHER_LABEL)
    counts['other'] = int(np.count_nonzero(is_other))
    keep = labelled if keep_other else labelled & ~is_other
    counts['kept'] = int(np.count_nonzero(keep))
    kept_labels = labels[keep].astype(str)
    values, label_counts = np.unique(kept_labels, return_counts=True)
    counts['per_label'] = {str(v): int(c) for v, c in zip(values, label_counts)}
    if UNKNOWN in counts['per_label']:
        raise DatasetError(
            f'{path}: {counts["per_label"][UNKNOWN]} samples are labelled '
            f'{UNKNOWN!r} ({counts["labels_from"]}): that name is reserved for the '
            "recognizer's rejection; rename that CF in the labels")
    arrays = {'wrench': wrench[keep], 'position': position[keep], 'quaternion': quaternion[keep],
              'labels': kept_labels, 'stamps_ns': stamps_ns[keep], 'log_times_ns': log_ns[keep]}
    return arrays, counts


def summarise_report(report: dict) -> str:
    """One line of the counts of a ``Dataset.report``."""
    return (f"{report['read_wrench']} wrench and {report['read_pose']} pose messages, "
            f"{report['paired']} paired ({report['unpaired_wrench']} wrench and "
            f"{report['unpaired_pose']} pose unpaired), {report['invalid']} invalid (NaN/inf or "
            f"bad quaternion), {report['unlabelled']} unlabelled, {report['other']} 'other'"
            f"{' kept' if report.get('keep_other') else ' dropped'}, {report['kept']} kept")


#: label given to every sample by ``load_recording`` (the recording's CFs are not known yet)
UNLABELLED = ''


def load_recording(path: str | Path, wrench_topic: str | None = None,
                   pose_topic: str | None = None, pair_tolerance_s: float = 0.001,
                   progress: bool | ProgressCallback = False,
                   fixture: FixturePose | None = None,
                   fixture_topic: str = FIXTURE_TOPIC) -> tuple[Dataset, int]:
    """Every paired, valid sample of one bag, labels unknown (for labelling it).

    Returns (dataset, bag start in ns): the dataset's samples in stamp order, each labelled
    ``UNLABELLED``, with the fixture pose of each (the bag's fixture topic, else ``fixture``,
    else none); its report counts as ``load_dataset``'s (nothing is unlabelled or other).
    The bag start is the log time segmentation files count from.
    """
    path = Path(path)
    if not 0 <= pair_tolerance_s <= MAX_SPAN_S:
        raise DatasetError(f'pair tolerance must be in [0, {MAX_SPAN_S:g}] s, got '
                           f'{pair_tolerance_s}')
    callback = StderrProgress() if progress is True else (progress or None)
    streams = read_streams(path, wrench_topic, pose_topic, None, False, callback,
                           fixture_topic=fixture_topic)
    if not len(streams.wrench_log_ns) or not len(streams.pose_log_ns):
        raise DatasetError(f'{path} holds {len(streams.wrench_log_ns)} wrench message(s) on '
                           f'{streams.wrench_topic} and {len(streams.pose_log_ns)} pose '
                           f'message(s) on {streams.pose_topic}: no sample to read (an empty '
                           'recording?)')
    duration_s = max(streams.end_ns - streams.start_ns, 0) / 1e9
    # One segment over the whole bag: every sample is kept, labelled UNLABELLED.
    whole = [Segment(0.0, duration_s + SEGMENT_END_TOLERANCE_S, UNLABELLED, 1)]
    arrays, counts = _bag_samples(streams, path, whole, 'the whole bag',
                                  int(round(pair_tolerance_s * 1e9)), keep_other=False)
    counts['per_label'] = {}
    counts['labels_from'] = 'none (labels unknown)'
    report = {k: v for k, v in counts.items() if k != 'path'}
    report['per_bag'] = [counts]
    report['pair_tolerance_s'] = float(pair_tolerance_s)
    if counts['kept'] == 0:
        raise DatasetError(f'no usable wrench/pose sample in {path}: {summarise_report(report)}')
    n = arrays['labels'].shape[0]
    poses = _fixture_per_sample(streams, arrays['stamps_ns'], fixture)
    report['fixture'] = poses is not None
    dataset = Dataset(wrench=arrays['wrench'], position=arrays['position'],
                      quaternion=arrays['quaternion'], labels=np.full(n, UNLABELLED),
                      stamps_ns=arrays['stamps_ns'], source=np.zeros(n, dtype=np.int64),
                      log_times_ns=arrays['log_times_ns'], paths=(str(path),), report=report,
                      fixture_position=None if poses is None else poses[0],
                      fixture_quaternion=None if poses is None else poses[1])
    return dataset, int(streams.start_ns)
