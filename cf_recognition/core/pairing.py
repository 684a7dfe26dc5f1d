"""Pairing of two sensor streams by header stamp: online with staleness (the recognizer), and
offline over whole recordings (:func:`pair_by_stamp`, the dataset loader). No rclpy.

The recognizer receives wrench and pose as separate messages. A sample exists only when both
are there for the same instant: :class:`StampPairer` matches them by stamp (exactly, or within
``tolerance_ns``) as they arrive, in either order, and tells which stream has gone quiet.

Rules, per stream ``s`` in ``STREAMS``:

- stamps must increase: a stamp at or before the last accepted one of its stream is rejected
  (``REJECT_BACKWARDS`` / ``REJECT_REPEATED``) and changes nothing, except after the stream was
  quiet for ``stale_timeout_ns`` (a restarted driver or simulator): then the stream starts over;
- a new message is matched with the pending message of the other stream closest in stamp within
  the tolerance; pending messages of the other stream older than that match (or older than
  ``stamp - tolerance``) can never be matched any more and are dropped as unpaired;
- a pending message received more than ``stale_timeout_ns`` ago is never used: it is dropped as
  stale, so a stopped pose stream can never lend an old pose to a new wrench;
- at most ``max_pending`` messages wait per stream; the oldest beyond that is dropped as unpaired.

Greedy matching is exact when the tolerance is below half the sample period (the usual case:
both streams share one clock and one rate). The pairer needs a clock only for staleness; it
takes any object with ``now_ns() -> int`` (monotonic), so tests drive it with a fake.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, NamedTuple, Protocol

import numpy as np

#: the two streams, in the order of the ``stream`` index arguments below
STREAMS = ('wrench', 'pose')
WRENCH = 0
POSE = 1

REJECT_BACKWARDS = 'stamp_backwards'
#: a stream that delivers only stamps earlier than its last for this long has restarted
#: (0.2 s: 20 samples at 100 Hz, far beyond a transport reordering, well within the 1 s in
#: which a restarted driver should be followed again)
RESTART_AFTER_NS = 200_000_000
REJECT_REPEATED = 'stamp_repeated'


class MonotonicClock(Protocol):
    """Anything that tells monotonic time in nanoseconds."""

    def now_ns(self) -> int:  # pragma: no cover - protocol
        ...


class SteadyClock:
    """The process's monotonic clock (``time.monotonic_ns``): unaffected by sim time or NTP."""

    @staticmethod
    def now_ns() -> int:
        return time.monotonic_ns()


class Pair(NamedTuple):
    """One matched sample: the wrench's stamp and the two payloads given to :meth:`add`."""

    stamp_ns: int
    wrench: Any
    pose: Any


class _Pending(NamedTuple):
    stamp_ns: int
    received_ns: int
    payload: Any


class _TwoStreams:
    """What every online pairer shares: stamp order per stream, restarts, staleness, counters.

    Counters (plain attributes, read them for diagnostics): ``received[s]``, ``paired``,
    ``unpaired[s]`` (dropped without a partner), ``stale_dropped[s]`` (dropped because
    received too long ago), ``rejected[reason][s]``, ``restarts[s]`` (backward jumps accepted
    after a quiet period).
    """

    def __init__(self, tolerance_ns: int, stale_timeout_ns: int,
                 clock: MonotonicClock | None, max_pending: int) -> None:
        if tolerance_ns < 0:
            raise ValueError(f'tolerance_ns must be >= 0, got {tolerance_ns}')
        if stale_timeout_ns <= 0:
            raise ValueError(f'stale_timeout_ns must be > 0, got {stale_timeout_ns}')
        if max_pending < 1:
            raise ValueError(f'max_pending must be >= 1, got {max_pending}')
        self.tolerance_ns = int(tolerance_ns)
        self.stale_timeout_ns = int(stale_timeout_ns)
        self.clock = clock if clock is not None else SteadyClock()
        self.max_pending = int(max_pending)
        self._last_stamp_ns: list[int | None] = [None, None]
        self._last_received_ns: list[int | None] = [None, None]
        #: receipt time of the first of an unbroken run of backward stamps, per stream
        self._backwards_since_ns: list[int | None] = [None, None]
        #: how long only earlier stamps must arrive before the stream counts as restarted
        self.restart_after_ns = RESTART_AFTER_NS
        self.received = [0, 0]
        self.paired = 0
        self.unpaired = [0, 0]
        self.stale_dropped = [0, 0]
        self.restarts = [0, 0]
        self.rejected: dict[str, list[int]] = {REJECT_BACKWARDS: [0, 0], REJECT_REPEATED: [0, 0]}
        #: reason the last :meth:`add` refused its message, or None if it was accepted
        self.last_rejection: str | None = None

    def _admit(self, stream: int, stamp_ns: int, now_ns: int) -> bool:
        """Check the stamp order of one message; False (and ``last_rejection``) if refused.

        A stamp at or before the stream's last one is refused, unless the source restarted:
        the stream was quiet for the stale timeout, or it has delivered nothing but earlier
        stamps for ``restart_after_ns`` (a driver restarted at once with its clock, or sim
        time, starting over). Then the stream starts over from this stamp. A lone message
        out of order is refused and changes nothing.
        """
        last_stamp = self._last_stamp_ns[stream]
        if last_stamp is not None and stamp_ns <= last_stamp:
            last_received = self._last_received_ns[stream]
            quiet = last_received is None or now_ns - last_received >= self.stale_timeout_ns
            since = self._backwards_since_ns[stream]
            if stamp_ns < last_stamp and since is None:
                self._backwards_since_ns[stream] = since = now_ns
            jumped_back = (stamp_ns < last_stamp and since is not None
                           and now_ns - since >= self.restart_after_ns)
            if not (quiet or jumped_back):
                reason = REJECT_REPEATED if stamp_ns == last_stamp else REJECT_BACKWARDS
                self.rejected[reason][stream] += 1
                self.last_rejection = reason
                return False
            self.restarts[stream] += 1
            self._restart(stream)
        self._backwards_since_ns[stream] = None
        self.last_rejection = None
        self._last_stamp_ns[stream] = stamp_ns
        self._last_received_ns[stream] = now_ns
        self.received[stream] += 1
        return True

    def _restart(self, stream: int) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def stale_streams(self) -> tuple[str, ...]:
        """Names of the streams that delivered something once but nothing for the timeout."""
        now_ns = self.clock.now_ns()
        return tuple(name for name, last in zip(STREAMS, self._last_received_ns)
                     if last is not None and now_ns - last > self.stale_timeout_ns)

    def silent_streams(self) -> tuple[str, ...]:
        """Names of the streams that never delivered an accepted message."""
        return tuple(name for name, last in zip(STREAMS, self._last_received_ns)
                     if last is None)

    def seconds_since_last(self, stream: int) -> float | None:
        """Seconds since ``stream`` delivered its last accepted message (None: never)."""
        last = self._last_received_ns[stream]
        return None if last is None else (self.clock.now_ns() - last) * 1e-9

    def reset(self) -> None:
        """Forget pending messages and stamp history (counters are kept)."""
        for stream in (WRENCH, POSE):
            self._restart(stream)
            self._last_stamp_ns[stream] = None
            self._last_received_ns[stream] = None
            self._backwards_since_ns[stream] = None


class StampPairer(_TwoStreams):
    """Match wrench and pose messages by stamp as they arrive.

    Parameters
    ----------
    tolerance_ns : int
        Largest stamp difference still paired (0 = exact stamps only).
    stale_timeout_ns : int
        A stream that delivered nothing for this long is stale; pending messages older than
        this (by receipt) are never paired.
    clock : MonotonicClock
        Source of receipt times.
    max_pending : int
        Messages kept per stream while waiting for their partner.

    Counters (plain attributes, read them for diagnostics): ``paired``, ``unpaired[s]``
    (dropped without a partner), ``stale_dropped[s]`` (dropped because received too long ago),
    ``rejected[reason][s]``, ``restarts[s]`` (backward jumps accepted after a quiet period).
    """

    def __init__(self, tolerance_ns: int, stale_timeout_ns: int,
                 clock: MonotonicClock | None = None, max_pending: int = 16) -> None:
        super().__init__(tolerance_ns, stale_timeout_ns, clock, max_pending)
        self._pending: tuple[deque[_Pending], deque[_Pending]] = (deque(), deque())

    def add(self, stream: int, stamp_ns: int, payload: Any) -> Pair | None:
        """Offer one message of ``stream`` (``WRENCH`` or ``POSE``).

        Returns the completed :class:`Pair`, or None when the message now waits for its
        partner or was rejected (then ``last_rejection`` names the reason).
        """
        now_ns = self.clock.now_ns()
        if not self._admit(stream, stamp_ns, now_ns):
            return None

        other = 1 - stream
        waiting = self._pending[other]
        oldest_ok_ns = stamp_ns - self.tolerance_ns
        # Partners older than the tolerance window can never match: every later stamp of
        # this stream is larger still.
        while waiting and waiting[0].stamp_ns < oldest_ok_ns:
            waiting.popleft()
            self.unpaired[other] += 1
        match = None
        best_ns = self.tolerance_ns + 1
        for index, entry in enumerate(waiting):
            diff_ns = abs(entry.stamp_ns - stamp_ns)
            if diff_ns < best_ns:
                best_ns, match = diff_ns, index
            elif entry.stamp_ns > stamp_ns:
                break
        if match is not None:
            for _ in range(match):
                waiting.popleft()
                self.unpaired[other] += 1
            partner = waiting.popleft()
            if now_ns - partner.received_ns <= self.stale_timeout_ns:
                self.paired += 1
                if stream == WRENCH:
                    return Pair(stamp_ns, payload, partner.payload)
                return Pair(partner.stamp_ns, partner.payload, payload)
            self.stale_dropped[other] += 1
        own = self._pending[stream]
        own.append(_Pending(stamp_ns, now_ns, payload))
        if len(own) > self.max_pending:
            own.popleft()
            self.unpaired[stream] += 1
        return None

    def pending(self, stream: int) -> int:
        """Messages of ``stream`` waiting for a partner."""
        return len(self._pending[stream])

    def _restart(self, stream: int) -> None:
        self._drop_all(stream, self.unpaired)

    def _drop_all(self, stream: int, counter: list[int]) -> None:
        counter[stream] += len(self._pending[stream])
        self._pending[stream].clear()


# ------------------------------------------------------------------ offline (whole recordings)
def pair_by_stamp(stamps_a_ns: np.ndarray, stamps_b_ns: np.ndarray,
                  tolerance_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs of two stamp series, nearest stamp within ``tolerance_ns``.

    Args:
        stamps_a_ns: (n_a,) int64, any order.
        stamps_b_ns: (n_b,) int64, any order.
        tolerance_ns: largest accepted |stamp_a - stamp_b| (0: exact matches only).

    Returns:
        (index_a, index_b), each (n_pairs,) int, sorted by index_a. Every a takes its nearest b;
        when two a's want the same b, the closer keeps it and the other stays unpaired.
    """
    a = np.asarray(stamps_a_ns, dtype=np.int64)
    b = np.asarray(stamps_b_ns, dtype=np.int64)
    if a.size == 0 or b.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy()
    order_b = np.argsort(b, kind='stable')
    sorted_b = b[order_b]
    right = np.searchsorted(sorted_b, a, side='left')
    left = np.clip(right - 1, 0, sorted_b.size - 1)
    right = np.clip(right, 0, sorted_b.size - 1)
    dist_left = np.abs(a - sorted_b[left])
    dist_right = np.abs(sorted_b[right] - a)
    nearest = np.where(dist_right < dist_left, right, left)
    dist = np.minimum(dist_left, dist_right)
    index_a = np.flatnonzero(dist <= int(tolerance_ns))
    index_b = nearest[index_a]
    dist = dist[index_a]
    # One b per a: order by (b, distance, a) and keep the first of each b.
    order = np.lexsort((index_a, dist, index_b))
    first = np.ones(order.size, dtype=bool)
    first[1:] = index_b[order][1:] != index_b[order][:-1]
    keep = np.sort(order[first])
    return index_a[keep], order_b[index_b[keep]]


# ------------------------------------------------------------------ streams of their own rates
#: how wrench and pose are put together (recognizer parameter ``pairing``, ``--pairing``):
#: ``exact`` one-to-one by stamp within the tolerance (the FRI: both in one packet);
#: ``nearest`` every wrench takes the pose of the closest stamp within the tolerance;
#: ``hold`` every wrench takes the pose interpolated at its stamp between the poses around it
PAIRING_MODES = ('exact', 'nearest', 'hold')
PAIR_EXACT, PAIR_NEAREST, PAIR_HOLD = PAIRING_MODES
#: default ``max_pose_age_s``: five periods of a 100 Hz pose stream, so one or two lost pose
#: messages are bridged but a stalled pose driver is not
DEFAULT_MAX_POSE_AGE_S = 0.05


def check_pairing(mode: str) -> str:
    """``mode`` if it is one of PAIRING_MODES, else ValueError naming them."""
    if mode not in PAIRING_MODES:
        raise ValueError(f'pairing {mode!r} is not one of {", ".join(PAIRING_MODES)}')
    return mode


def interpolate_pose(t0_ns: int, pose0, t1_ns: int, pose1, t_ns: int) -> tuple[float, ...]:
    """Pose at ``t_ns`` between (x, y, z, qx, qy, qz, qw) poses at ``t0_ns`` < ``t1_ns``.

    Position linear, orientation by slerp along the shorter arc (q and -q are one rotation);
    the result's quaternion has the norm of unit inputs (1 within rounding).
    """
    u = (t_ns - t0_ns) / (t1_ns - t0_ns)
    x0, y0, z0, ax, ay, az, aw = pose0
    x1, y1, z1, bx, by, bz, bw = pose1
    dot = ax * bx + ay * by + az * bz + aw * bw
    if dot < 0.0:
        bx, by, bz, bw, dot = -bx, -by, -bz, -bw, -dot
    if dot > 0.9995:
        # Nearly the same rotation: lerp and normalise (slerp's sin ratio is 0/0 here).
        qx, qy, qz, qw = (ax + u * (bx - ax), ay + u * (by - ay), az + u * (bz - az),
                          aw + u * (bw - aw))
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    else:
        theta = math.acos(dot)
        sin_theta = math.sin(theta)
        c0 = math.sin((1.0 - u) * theta) / sin_theta
        c1 = math.sin(u * theta) / sin_theta
        qx, qy, qz, qw = (c0 * ax + c1 * bx, c0 * ay + c1 * by, c0 * az + c1 * bz,
                          c0 * aw + c1 * bw)
    return (x0 + u * (x1 - x0), y0 + u * (y1 - y0), z0 + u * (z1 - z0), qx, qy, qz, qw)


#: what became of a wrench in nearest/hold pairing besides a pair (offline counts' keys)
STALE_POSE = 'stale_pose'     # the newest pose before it is older than max_pose_age
POSE_GAP = 'pose_gap'         # hold: the poses around it are farther apart than max_pose_age


class PoseSampler(_TwoStreams):
    """Give every wrench a pose at its own stamp: ``nearest`` or ``hold`` (see PAIRING_MODES).

    Poses are payloads ``(x, y, z, qx, qy, qz, qw)`` (any 7-sequence; a copy is kept). A
    wrench is decided once a pose at or after its stamp has arrived (until then it waits, at
    most ``max_pending`` of them, each at most the stale timeout), so a wrench stream faster
    than the pose stream loses nothing; :meth:`add` returns the completed pairs, oldest first
    (a pose can complete several wrenches). Pair.pose is a 7-tuple.

    - ``nearest``: the pose of the closest stamp, if within ``tolerance_ns``, else unpaired.
    - ``hold``: interpolated between the poses just before and after the wrench's stamp
      (:func:`interpolate_pose`; a pose of the same stamp is used as it is). A wrench whose
      newest earlier pose is older than ``max_pose_age_ns`` is stale (``stale_pose``);
      one between poses farther apart than that is refused (``pose_gap``): nothing is made
      up across a gap in the pose stream.

    Stamp order, restarts and receipt staleness are as in :class:`StampPairer`.
    """

    def __init__(self, mode: str, tolerance_ns: int, max_pose_age_ns: int,
                 stale_timeout_ns: int, clock: MonotonicClock | None = None,
                 max_pending: int = 16) -> None:
        super().__init__(tolerance_ns, stale_timeout_ns, clock, max_pending)
        if check_pairing(mode) == PAIR_EXACT:
            raise ValueError('PoseSampler pairs nearest or hold; exact is StampPairer')
        if max_pose_age_ns <= 0:
            raise ValueError(f'max_pose_age_ns must be > 0, got {max_pose_age_ns}')
        self.mode = mode
        self.max_pose_age_ns = int(max_pose_age_ns)
        self._hold = mode == PAIR_HOLD
        #: the two newest poses as (stamp_ns, pose 7-tuple): [older, newer]
        self._poses: list[tuple[int, tuple]] = []
        self._wrenches: deque[_Pending] = deque()
        self.stale_pose = 0
        self.pose_gap = 0

    def add(self, stream: int, stamp_ns: int, payload: Any) -> tuple[Pair, ...]:
        """Offer one message; returns the pairs it completes (often none).

        A refused message returns () with ``last_rejection`` naming the reason.
        """
        now_ns = self.clock.now_ns()
        if not self._admit(stream, stamp_ns, now_ns):
            return ()
        if stream == POSE:
            return self._add_pose(stamp_ns, tuple(payload), now_ns)
        poses = self._poses
        if poses and poses[-1][0] >= stamp_ns:
            # Already bracketed (the pose stream runs ahead): decide at once.
            pair = self._decide(_Pending(stamp_ns, now_ns, payload))
            return () if pair is None else (pair,)
        if self._hold and poses and stamp_ns - poses[-1][0] > self.max_pose_age_ns:
            self.stale_pose += 1
            self.stale_dropped[POSE] += 1
            return ()
        waiting = self._wrenches
        waiting.append(_Pending(stamp_ns, now_ns, payload))
        if len(waiting) > self.max_pending:
            waiting.popleft()
            self.unpaired[WRENCH] += 1
        return ()

    def _add_pose(self, stamp_ns: int, pose: tuple, now_ns: int) -> tuple[Pair, ...]:
        poses = self._poses
        poses.append((stamp_ns, pose))
        if len(poses) > 2:
            del poses[0]
        waiting = self._wrenches
        if not waiting or waiting[0].stamp_ns > stamp_ns:
            return ()
        out = []
        while waiting and waiting[0].stamp_ns <= stamp_ns:
            entry = waiting.popleft()
            if now_ns - entry.received_ns > self.stale_timeout_ns:
                self.stale_dropped[WRENCH] += 1
                continue
            pair = self._decide(entry)
            if pair is not None:
                out.append(pair)
        return tuple(out)

    def _decide(self, wrench: _Pending) -> Pair | None:
        """Pair a wrench whose stamp is at or before the newest pose (None: counted drop)."""
        t_ns = wrench.stamp_ns
        t1, pose1 = self._poses[-1]
        before = self._poses[0] if len(self._poses) == 2 and self._poses[0][0] <= t_ns else None
        if t1 == t_ns:
            pose = pose1
        elif self._hold:
            if before is None:
                self.unpaired[WRENCH] += 1  # older than every pose kept
                return None
            t0, pose0 = before
            if t_ns - t0 > self.max_pose_age_ns:
                self.stale_pose += 1
                self.stale_dropped[POSE] += 1
                return None
            if t1 - t0 > self.max_pose_age_ns:
                self.pose_gap += 1
                self.unpaired[WRENCH] += 1
                return None
            pose = pose0 if t0 == t_ns else interpolate_pose(t0, pose0, t1, pose1, t_ns)
        else:
            best_ns, pose = t1 - t_ns, pose1
            if before is not None and t_ns - before[0] <= best_ns:
                best_ns, pose = t_ns - before[0], before[1]
            if best_ns > self.tolerance_ns:
                self.unpaired[WRENCH] += 1
                return None
        self.paired += 1
        return Pair(t_ns, wrench.payload, pose)

    def pending(self, stream: int) -> int:
        """Wrenches waiting for a later pose (poses never wait: 0)."""
        return len(self._wrenches) if stream == WRENCH else 0

    def _restart(self, stream: int) -> None:
        if stream == WRENCH:
            self.unpaired[WRENCH] += len(self._wrenches)
            self._wrenches.clear()
        else:
            self._poses.clear()


def sample_poses(mode: str, wrench_ns: np.ndarray, pose_ns: np.ndarray, poses: np.ndarray,
                 tolerance_ns: int, max_pose_age_ns: int) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray, dict[str, int]]:
    """Offline :class:`PoseSampler`: a pose for each wrench stamp of a whole recording.

    Args:
        mode: ``nearest`` or ``hold``.
        wrench_ns: (n_w,) int64 wrench stamps, increasing.
        pose_ns: (n_p,) int64 pose stamps, increasing.
        poses: (n_p, 7) x, y, z, qx, qy, qz, qw.

    Returns:
        (index_w, pose (n, 7), index_p, counts): the wrenches that got a pose, that pose, the
        index of the latest pose it was made from (for its log time), and ``counts`` with
        ``stale_pose``, ``pose_gap``, ``unpaired_wrench`` (no pose near/around it) and
        ``unpaired_pose`` (poses no paired wrench was made from).
    """
    if check_pairing(mode) == PAIR_EXACT:
        raise ValueError('sample_poses pairs nearest or hold')
    w = np.asarray(wrench_ns, dtype=np.int64)
    t = np.asarray(pose_ns, dtype=np.int64)
    poses = np.asarray(poses, dtype=float)
    counts = {STALE_POSE: 0, POSE_GAP: 0, 'unpaired_wrench': int(w.size),
              'unpaired_pose': int(t.size)}
    if w.size == 0 or t.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, np.zeros((0, 7)), empty.copy(), counts
    after = np.searchsorted(t, w, side='left')          # first pose at or after the wrench
    has_after = after < t.size
    after_c = np.minimum(after, t.size - 1)
    exact = has_after & (t[after_c] == w)
    before = after - 1
    has_before = before >= 0
    before_c = np.maximum(before, 0)
    if mode == PAIR_NEAREST:
        d_after = np.where(has_after, t[after_c] - w, np.iinfo(np.int64).max)
        d_before = np.where(has_before, w - t[before_c], np.iinfo(np.int64).max)
        use_before = d_before <= d_after
        best = np.where(use_before, d_before, d_after)
        ok = best <= int(tolerance_ns)
        index_w = np.flatnonzero(ok)
        index_p = np.where(use_before, before_c, after_c)[index_w]
        counts['unpaired_wrench'] = int(w.size - index_w.size)
        counts['unpaired_pose'] = int(t.size - np.unique(index_p).size)
        return index_w, poses[index_p].copy(), index_p, counts
    age = w - t[before_c]
    stale = ~exact & has_before & (age > max_pose_age_ns)
    gap = ~exact & ~stale & has_before & has_after & (t[after_c] - t[before_c] > max_pose_age_ns)
    ok = exact | (has_before & has_after & ~stale & ~gap)
    index_w = np.flatnonzero(ok)
    a, b = before_c[index_w], after_c[index_w]
    out = poses[b].copy()
    between = ~exact[index_w]
    for k in np.flatnonzero(between):  # slerp per sample: only the wrench samples between two poses
        out[k] = interpolate_pose(int(t[a[k]]), poses[a[k]], int(t[b[k]]), poses[b[k]],
                                  int(w[index_w[k]]))
    counts[STALE_POSE] = int(np.count_nonzero(stale))
    counts[POSE_GAP] = int(np.count_nonzero(gap))
    counts['unpaired_wrench'] = int(w.size - index_w.size - counts[STALE_POSE])
    used = np.unique(np.concatenate([b, a[between]]))
    counts['unpaired_pose'] = int(t.size - used.size)
    return index_w, out, b, counts
