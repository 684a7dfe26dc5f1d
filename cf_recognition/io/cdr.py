"""The one hand-written CDR codec: the few message layouts read and written without a
deserializer (the recognizer's hot path, and bags read by the thousand).

Layout (XCDR1, what rclpy's serializer, rmw_fastrtps and rosbags write; the tests check
against the first two): a 4-byte encapsulation header (``00 01`` little endian, ``00 00``
big endian), then plain CDR, every primitive aligned to its size counted from the end of
that header. A ``*Stamped`` message of doubles (geometry_msgs/WrenchStamped: 6,
PoseStamped: 7) is ``stamp.sec`` int32, ``stamp.nanosec`` uint32, ``frame_id`` (uint32 length
including the NUL, the bytes), padding to 8, the doubles.

Readers: :func:`unpack_stamped` (one message), :func:`decode_stamped` (many messages of one
length at once, numpy). Writers: :func:`string_cdr` (std_msgs/String),
:class:`LabelledValuesCdr` (the recognizer's per-CF DiagnosticArray) and
:class:`NamedValuesCdr` (its numeric per-CF sensor_msgs/JointState). Stamps: :func:`stamp_ns`
for any message stamp (rclpy or rosbags), :func:`split_ns` for the reverse.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

__all__ = ['CDR_LE', 'LabelledValuesCdr', 'NamedValuesCdr', 'decode_stamped',
           'header_stamp_ns', 'split_ns', 'stamp_ns', 'string_cdr', 'unpack_stamped']

NS_PER_S = 1_000_000_000
#: encapsulation header of little-endian plain CDR, with its two option bytes
CDR_LE = b'\x00\x01\x00\x00'
_ENDIAN = {b'\x00\x01': '<', b'\x00\x00': '>'}              # CDR_LE, CDR_BE (XCDR1)
_HEAD = {e: struct.Struct(e + 'iII') for e in '<>'}          # stamp.sec, .nanosec, len(frame_id)
_DOUBLES = {(e, n): struct.Struct(f'{e}{n}d') for e in '<>' for n in (6, 7)}
#: diagnostic_msgs/DiagnosticStatus.OK (a byte)
_LEVEL_OK = b'\x00'


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (anything with ``sec`` and ``nanosec``) -> integer ns."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def split_ns(ns: int) -> tuple[int, int]:
    """Integer ns -> (sec, nanosec) of a builtin_interfaces/Time."""
    return divmod(int(ns), NS_PER_S)


# --------------------------------------------------------------------------------- readers
def header_stamp_ns(buf: bytes) -> int:
    """header.stamp of any serialized message that starts with a std_msgs/Header, in ns."""
    sec, nanosec, _ = _HEAD[_ENDIAN[buf[:2]]].unpack_from(buf, 4)
    return sec * NS_PER_S + nanosec


def unpack_stamped(buf: bytes, n_doubles: int) -> tuple[int, bytes, tuple]:
    """(stamp_ns, frame_id bytes, the doubles) of one serialized ``*Stamped`` of doubles.

    Raises KeyError (an encapsulation other than plain CDR) or struct.error (too short): the
    caller falls back to a full deserializer.
    """
    endian = _ENDIAN[buf[:2]]
    sec, nanosec, n = _HEAD[endian].unpack_from(buf, 4)
    end = 12 + n                       # data offset after frame_id (length includes its NUL)
    values = _DOUBLES[endian, n_doubles].unpack_from(buf, 4 + ((end + 7) & ~7))
    return sec * NS_PER_S + nanosec, buf[16:15 + n], values


def decode_stamped(raws: Sequence[bytes], n_doubles: int
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """Header stamps (n,) int64 and doubles (n, n_doubles) of many little-endian messages.

    Vectorised: only for messages that all share one length and one frame_id length (one
    recording's stream, as a rule). None if they do not, or are not little-endian plain CDR:
    decode those one at a time.
    """
    if not raws:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n_doubles))
    length = len(raws[0])
    if length < 16 or any(len(r) != length for r in raws):
        return None
    buf = np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), length)
    if not (np.all(buf[:, 0] == 0) and np.all(buf[:, 1] == 1)):
        return None
    header = np.ascontiguousarray(buf[:, 4:16]).view('<u4')
    string_length = header[:, 2]
    if not np.all(string_length == string_length[0]):
        return None
    body = 16 + int(string_length[0]) - 4
    start = 4 + (body + 7) // 8 * 8
    if start + 8 * n_doubles != length:
        return None
    stamps = header[:, 0].view('<i4').astype(np.int64) * NS_PER_S + header[:, 1]
    values = np.ascontiguousarray(buf[:, start:]).view('<f8')
    return stamps, values.copy()


# --------------------------------------------------------------------------------- writers
_U32 = struct.Struct('<I').pack
#: zero bytes that align an offset o to 4, indexed by o & 3
_PADS = (b'', b'\x00\x00\x00', b'\x00\x00', b'\x00')


class _CdrWriter:
    """Plain little-endian CDR (XCDR1) after the encapsulation header, appended piecewise."""

    def __init__(self, offset: int = 0) -> None:
        self.parts: list[bytes] = []
        self.offset = offset  # bytes written since the end of the encapsulation header

    def align(self, size: int) -> None:
        pad = -self.offset % size
        if pad:
            self.parts.append(b'\x00' * pad)
            self.offset += pad

    def raw(self, data: bytes) -> None:
        self.parts.append(data)
        self.offset += len(data)

    def u32(self, value: int) -> None:
        self.align(4)
        self.raw(struct.pack('<I', value))

    def string(self, text: bytes) -> None:
        self.u32(len(text) + 1)
        self.raw(text + b'\x00')


def string_cdr(text: str) -> bytes:
    """A serialized std_msgs/String (publishable as bytes by any String publisher)."""
    writer = _CdrWriter()
    writer.string(text.encode())
    return CDR_LE + b''.join(writer.parts)


class LabelledValuesCdr:
    """A serialized diagnostic_msgs/DiagnosticArray of per-CF values, built straight into CDR.

    One DiagnosticStatus (level OK, ``name``, ``hardware_id``) whose KeyValues are (CF label,
    '%.6g' of the value), so ``ros2 topic echo`` alone says which value is which CF.
    Everything up to the first value is fixed per model; :meth:`serialize` writes the stamp
    and the values around it.
    """

    def __init__(self, name: str, labels: Sequence[str], hardware_id: str = '') -> None:
        head = _CdrWriter(offset=8)          # after stamp.sec and stamp.nanosec
        head.string(b'')                     # header.frame_id
        head.u32(1)                          # one DiagnosticStatus
        head.raw(_LEVEL_OK)                  # level (a byte)
        head.string(name.encode())
        head.string(b'')                     # message
        head.string(hardware_id.encode())
        head.u32(len(labels))                # values
        self._head = b''.join(head.parts)
        self._head_end = head.offset
        # Each key (length, text, NUL) with the padding that brings its value's length
        # field to a multiple of 4: after an aligned start that padding is fixed per key.
        self._keys = []
        for label in labels:
            key = _CdrWriter()
            key.string(str(label).encode())
            key.align(4)
            self._keys.append(b''.join(key.parts))
        self._stamp = struct.Struct('<iI').pack

    def serialize(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """Bytes of the DiagnosticArray with header.stamp = ``stamp_ns`` and these values."""
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        parts = [CDR_LE, self._stamp(sec, nanosec), self._head]
        offset = self._head_end
        for key, value in zip(self._keys, values):
            text = b'%.6g' % value
            parts += (_PADS[offset & 3], key, _U32(len(text) + 1), text, b'\x00')
            offset += (-offset & 3) + len(key) + len(text) + 5
        return b''.join(parts)


class NamedValuesCdr:
    """A serialized sensor_msgs/JointState carrying one float64 per name in ``position``.

    The recognizer's numeric per-CF outputs: ``name`` = the CF labels, ``position`` = their
    values, ``velocity`` and ``effort`` empty, ``header.stamp`` the input sample's; a plot tool
    takes ``position[i]`` by field path. Everything but the stamp and the values is fixed per
    model and written once.
    """

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        head = _CdrWriter(offset=8)          # after stamp.sec and stamp.nanosec
        head.string(frame_id.encode())       # header.frame_id
        head.u32(len(names))                 # name
        for name in names:
            head.string(str(name).encode())
        head.u32(len(names))                 # position: the count, then the doubles at 8
        if names:                            # (an empty sequence has no element to align)
            head.align(8)
        self._head = b''.join(head.parts)
        self._values = struct.Struct(f'<{len(names)}d').pack
        self._stamp = struct.Struct('<iI').pack
        self._tail = b'\x00' * 8             # velocity and effort: empty (counts only)

    def serialize(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """Bytes of the JointState with header.stamp = ``stamp_ns`` and position = values."""
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        return b''.join((CDR_LE, self._stamp(sec, nanosec), self._head, self._values(*values),
                         self._tail))
