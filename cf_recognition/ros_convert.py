"""Messages <-> numpy at the node boundary (used by the nodes, never by the core).

Reading is built for the recognizer's hot path: a message's fields go straight into a
preallocated row, and the only checks are the cheap ones (finite values, quaternion norm).
Writing builds the labelled per-CF messages once per model and only refreshes their values.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped

#: reasons a message is refused (keys of the recognizer's ``invalid`` counters)
INVALID_NON_FINITE = 'non_finite'
INVALID_ZERO_QUATERNION = 'zero_quaternion'
INVALID_UNNORMALISED_QUATERNION = 'unnormalised_quaternion'
INVALID_FRAME_ID = 'unexpected_frame_id'

#: below this squared norm a quaternion carries no orientation at all
_ZERO_QUATERNION_NORM2 = 1e-12


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def read_wrench_into(msg: WrenchStamped, out: np.ndarray) -> str | None:
    """Copy (fx, fy, fz, tx, ty, tz) in N and N m into ``out`` (shape (6,)).

    Returns None if the values are usable, else the reason (``INVALID_NON_FINITE``); ``out``
    is left untouched then.
    """
    f = msg.wrench.force
    t = msg.wrench.torque
    fx, fy, fz, tx, ty, tz = f.x, f.y, f.z, t.x, t.y, t.z
    total = fx + fy + fz + tx + ty + tz
    if total - total != 0.0:  # NaN or inf anywhere (or a sum beyond 1e308)
        return INVALID_NON_FINITE
    out[0] = fx
    out[1] = fy
    out[2] = fz
    out[3] = tx
    out[4] = ty
    out[5] = tz
    return None


def read_pose_into(msg: PoseStamped, out: np.ndarray, norm_tol: float) -> str | None:
    """Copy position (x, y, z) in m and quaternion (x, y, z, w) into ``out`` (shape (7,)).

    Returns None if usable, else the reason: ``INVALID_NON_FINITE``, ``INVALID_ZERO_QUATERNION``
    or ``INVALID_UNNORMALISED_QUATERNION`` (| ||q|| - 1 | > ``norm_tol``); ``out`` is left
    untouched then.
    """
    p = msg.pose.position
    q = msg.pose.orientation
    x, y, z, qx, qy, qz, qw = p.x, p.y, p.z, q.x, q.y, q.z, q.w
    total = x + y + z + qx + qy + qz + qw
    if total - total != 0.0:
        return INVALID_NON_FINITE
    norm2 = qx * qx + qy * qy + qz * qz + qw * qw
    if norm2 < _ZERO_QUATERNION_NORM2:
        return INVALID_ZERO_QUATERNION
    if abs(norm2 ** 0.5 - 1.0) > norm_tol:
        return INVALID_UNNORMALISED_QUATERNION
    out[0] = x
    out[1] = y
    out[2] = z
    out[3] = qx
    out[4] = qy
    out[5] = qz
    out[6] = qw
    return None


def wrench_stamped(stamp_ns: int, wrench: Sequence[float], frame_id: str = 'tool'
                   ) -> WrenchStamped:
    """A WrenchStamped from (fx, fy, fz, tx, ty, tz) in N and N m."""
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    f = msg.wrench.force
    t = msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(v) for v in wrench)
    return msg


def pose_stamped(stamp_ns: int, position: Sequence[float], quaternion_xyzw: Sequence[float],
                 frame_id: str = 'base') -> PoseStamped:
    """A PoseStamped from a position (m) and a quaternion (x, y, z, w)."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    p = msg.pose.position
    q = msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    q.x, q.y, q.z, q.w = (float(v) for v in quaternion_xyzw)
    return msg


class LabelledValues:
    """A DiagnosticArray with one status whose KeyValues are (CF label, value), reused.

    ``ros2 topic echo`` of it alone says which value belongs to which CF. Built once per
    model; :meth:`fill` refreshes stamp and values in place before each publish.
    """

    def __init__(self, name: str, labels: Sequence[str], hardware_id: str = '') -> None:
        self._key_values = [KeyValue(key=str(label), value='') for label in labels]
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=name,
                                  hardware_id=hardware_id, values=self._key_values)
        self.msg = DiagnosticArray(status=[status])
        # The status holds the same KeyValue objects: refresh them without new lists.
        self._key_values = self.msg.status[0].values

    def fill(self, stamp, values: Sequence[float]) -> DiagnosticArray:
        """Set header.stamp (a builtin_interfaces/Time) and the values ('%.6g')."""
        self.msg.header.stamp = stamp
        for key_value, value in zip(self._key_values, values):
            key_value.value = '%.6g' % value
        return self.msg


def labelled_values_to_dict(msg: DiagnosticArray) -> dict[str, float]:
    """The (label -> value) mapping of a message built by :class:`LabelledValues`."""
    return {kv.key: float(kv.value) for kv in msg.status[0].values}


def key_values(pairs) -> list[KeyValue]:
    """KeyValues from (key, value) pairs; values formatted with str()."""
    return [KeyValue(key=str(k), value=str(v)) for k, v in pairs]
