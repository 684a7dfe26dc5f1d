"""``cf-recognition play BAG [BAG...]``: publish recordings over DDS, as ``ros2 bag play`` does.

The embedded default has no ``ros2 bag``; this replays a rosbag2 (mcap or sqlite3, read with
rosbags) into the live graph, so the recognizer can be fed a real robot's recording:

- every message goes out at its recorded log time (``--rate`` scales the pace), as the CDR
  bytes stored in the bag (``Publisher.publish(bytes)``: no message object is built);
- each topic is offered with the QoS its publishers offered when it was recorded (the bag's
  ``offered_qos_profiles``; several publishers are merged as rosbag2 does: reliable and
  transient-local only if all were), else reliable and transient local (depth 10), which
  every subscriber accepts, best-effort and latched ones included;
- ``--topics`` plays a subset, ``--remap FROM:=TO`` renames, ``--start-offset S`` skips the
  first S seconds of each bag, ``--loop`` starts over; bags play one after another;
- header stamps stay as recorded, or with ``--restamp`` are shifted so that each pass of a bag
  starts at the wall-clock time it is played (one shift for all its topics, so messages that
  shared a stamp still do: wrench and pose keep pairing; differences are kept as recorded);
- a progress line on stderr, and a summary: messages published per topic, topics skipped
  because their type is not installed (counted), late messages.
"""
from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.bagread import BAG_READ_ERRORS

HELP = 'publish rosbag2 recordings over DDS with their recorded timing and QoS (ros2 bag play)'

#: a message published later than this after its due time counts as late
LATE_S = 0.05
#: how long best-effort publishers stay after the last message (nothing acknowledges them)
BEST_EFFORT_LINGER_S = 0.5


#: longest single sleep, so Ctrl-C and the progress line stay responsive
_MAX_SLEEP_S = 0.1
DEFAULT_DEPTH = 10


def positive_rate(value: str) -> float:
    """argparse type of ``--rate``: a finite factor > 0."""
    try:
        rate = float(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected a number > 0, got {value!r}') from err
    if not (math.isfinite(rate) and rate > 0):
        raise argparse.ArgumentTypeError(f'the rate must be a finite factor > 0 (1 = as '
                                         f'recorded), got {value}')
    return rate


def _non_negative(value: str) -> float:
    try:
        number = float(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected seconds >= 0, got {value!r}') from err
    if not (math.isfinite(number) and number >= 0):
        raise argparse.ArgumentTypeError(f'expected seconds >= 0, got {value}')
    return number


def _absolute(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def check_topic_name(name: str, option: str) -> str:
    """``name`` if it is a valid fully qualified ROS topic name, else a one-line error."""
    from rclpy.exceptions import NameValidationException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    try:
        validate_full_topic_name(name)
    except NameValidationException as err:
        reason = str(err).splitlines()[0].partition(': ')[2] or 'invalid'
        raise CFRecognitionError(f'{option}: {name!r} is not a valid topic name '
                                 f'({reason})') from None
    return name


def parse_remaps(values: Sequence[str] | None) -> dict[str, str]:
    """``FROM:=TO`` strings -> {absolute FROM: absolute TO} (both valid topic names)."""
    remaps = {}
    for value in values or ():
        source, sep, target = value.partition(':=')
        if not sep or not source.strip() or not target.strip():
            raise CFRecognitionError(f'--remap {value!r}: expected FROM:=TO, e.g. '
                                     '/fri/wrench:=/robot/wrench')
        remaps[_absolute(source.strip())] = check_topic_name(_absolute(target.strip()),
                                                             f'--remap {value!r}')
    return remaps


def restamp_cdr(raw: bytes, offset_ns: int) -> bytes:
    """CDR bytes of a message whose first field is a std_msgs/Header, stamp + ``offset_ns``.

    The stamp is the first thing after the 4-byte encapsulation header: int32 sec and uint32
    nanosec, little or big endian as the header's second byte says (1 = little).
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ValueError('not plain CDR (XCDR1) bytes')
    fmt = '<iI' if raw[1] == 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, raw, 4)
    sec, nanosec = divmod(sec * 1_000_000_000 + nanosec + int(offset_ns), 1_000_000_000)
    out = bytearray(raw)
    struct.pack_into(fmt, out, 4, sec, nanosec)
    return bytes(out)


def playback_qos(offered: Sequence) -> dict:
    """QoS settings to offer a topic with, from the rosbags ``Qos`` profiles it was recorded with.

    Returns keyword arguments of ``rclpy.qos.QoSProfile`` as names (``reliability``:
    'reliable' | 'best_effort', ``durability``: 'volatile' | 'transient_local', ``depth``).
    No profile: reliable and transient local, the offer every subscription accepts (best
    effort or reliable, volatile or latched: a recognizer waiting for a latched stand pose
    gets it too). Several: reliable (transient local) only if every one was, as rosbag2's
    player adapts the offers of several recorded publishers.
    """
    if not offered:
        return {'reliability': 'reliable', 'durability': 'transient_local',
                'depth': DEFAULT_DEPTH}
    reliable = all(q.reliability.name == 'RELIABLE' for q in offered)
    transient = all(q.durability.name == 'TRANSIENT_LOCAL' for q in offered)
    depths = [int(q.depth) for q in offered if q.history.name == 'KEEP_LAST' and q.depth > 0]
    return {'reliability': 'reliable' if reliable else 'best_effort',
            'durability': 'transient_local' if transient else 'volatile',
            'depth': max(depths) if depths else DEFAULT_DEPTH}


@dataclass
class TopicPlan:
    """One recorded topic: what it is, where it goes, how it is offered."""

    name: str
    msgtype: str
    out_name: str
    qos: dict
    has_header: bool
    skipped_reason: str | None = None
    published: int = 0
    skipped: int = 0


@dataclass
class PlayStats:
    """What a play did (the summary)."""

    topics: dict[str, TopicPlan] = field(default_factory=dict)
    published: int = 0
    skipped: int = 0
    late: int = 0
    max_late_s: float = 0.0
    passes: int = 0
    wall_s: float = 0.0
    bag_s: float = 0.0
    not_restamped: int = 0


def _bag_reader(path: Path):
    """The bag opened as every reader of the package opens one (``io.bagread.open_bag``:
    metadata bounded and checked, storage files regular, read errors one line)."""
    from cf_recognition.io.bagread import open_bag

    return open_bag(path)


def plan_topics(reader, wanted: Sequence[str] | None, remaps: dict[str, str],
                message_class) -> dict[str, TopicPlan]:
    """A TopicPlan per topic of an open reader (``wanted``: absolute names to play, or all)."""
    plans: dict[str, TopicPlan] = {}
    for conn in reader.connections:
        if wanted is not None and conn.topic not in wanted:
            continue
        plan = plans.get(conn.topic)
        offered = list(getattr(conn.ext, 'offered_qos_profiles', []) or [])
        if plan is None:
            fields = reader.typestore.fielddefs.get(conn.msgtype, ((), ()))[1]
            has_header = bool(fields) and fields[0][1][1] == 'std_msgs/msg/Header'
            reason = None
            try:
                message_class(conn.msgtype)
            except ValueError as err:
                reason = str(err)
            plans[conn.topic] = TopicPlan(conn.topic, conn.msgtype,
                                          remaps.get(conn.topic, conn.topic),
                                          playback_qos(offered), has_header, reason)
        elif offered:
            plan.qos = playback_qos(offered)
    return plans


class Player:
    """Publishes bags with one rclpy node (``context``: an initialised rclpy Context)."""

    def __init__(self, context, rate: float = 1.0, topics: Sequence[str] | None = None,
                 remaps: dict[str, str] | None = None, start_offset_s: float = 0.0,
                 restamp: bool = False, loop: bool = False, node_name: str = 'cf_player',
                 progress: TextIO | None = None):
        import rclpy.node

        self.rate = positive_rate(str(rate))
        self.topics = None if not topics else {_absolute(t) for t in topics}
        self.remaps = dict(remaps or {})
        self.start_offset_ns = int(round(start_offset_s * 1e9))
        self.restamp = restamp
        self.loop = loop
        self.progress = progress
        self.node = rclpy.node.Node(node_name, context=context)
        self.stats = PlayStats()
        self._publishers: dict[str, object] = {}
        self._stop = False
        #: messages to publish per pass and the log time they span (set by prepare)
        self._playable = 0
        self._playable_span_ns = 0

    def stop(self) -> None:
        """Ask a running ``play`` to return after the current message."""
        self._stop = True

    def destroy(self) -> None:
        self.node.destroy_node()

    def _publisher(self, plan: TopicPlan):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from cf_recognition.ros.recorder_node import message_class

        pub = self._publishers.get(plan.out_name)
        if pub is None:
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=plan.qos['depth'],
                reliability=(ReliabilityPolicy.RELIABLE if plan.qos['reliability'] == 'reliable'
                             else ReliabilityPolicy.BEST_EFFORT),
                durability=(DurabilityPolicy.TRANSIENT_LOCAL
                            if plan.qos['durability'] == 'transient_local'
                            else DurabilityPolicy.VOLATILE))
            pub = self.node.create_publisher(message_class(plan.msgtype), plan.out_name, qos)
            self._publishers[plan.out_name] = pub
        return pub

    def prepare(self, bags: Sequence[Path]) -> dict[str, TopicPlan]:
        """Open every bag once: plan its topics and create the publishers (before discovery)."""
        from cf_recognition.ros.recorder_node import message_class

        self._playable = 0
        self._playable_span_ns = 0
        for bag in bags:
            with _bag_reader(Path(bag)) as reader:
                found = {c.topic for c in reader.connections}
                if self.topics is not None and not self.topics & found:
                    raise CFRecognitionError(
                        f'{bag}: none of --topics {sorted(self.topics)} is in the bag; it has '
                        + ', '.join(f'{c.topic} [{c.msgtype}]' for c in reader.connections))
                for name, plan in plan_topics(reader, self.topics, self.remaps,
                                              message_class).items():
                    known = self.stats.topics.setdefault(name, plan)
                    if known.msgtype != plan.msgtype:
                        raise CFRecognitionError(f'topic {name} is {known.msgtype} in one bag '
                                                 f'and {plan.msgtype} in {bag}: play them apart')
                playable = sum(c.msgcount for c in reader.connections
                               if c.topic in self.stats.topics
                               and self.stats.topics[c.topic].skipped_reason is None)
                self._playable += playable
                if playable:
                    # rosbags' end time is the last log time + 1 ns
                    first_ns = int(reader.start_time) + self.start_offset_ns
                    self._playable_span_ns += max(int(reader.end_time) - 1 - first_ns, 0)
        if self.loop and self._playable_span_ns <= 0:
            raise CFRecognitionError(
                'nothing to loop: ' + ('the bags hold no message of a topic that can be '
                                       'published' if not self._playable else
                                       'every message to play has the same log time')
                + f' ({", ".join(map(str, bags))}); play them without --loop')
        for plan in self.stats.topics.values():
            if plan.skipped_reason is None:
                self._publisher(plan)
        return self.stats.topics

    def flush(self, timeout_s: float = 5.0) -> list[str]:
        """Let the last messages leave before the publishers go; returns those not acked.

        Reliable publishers: wait (bounded) until every subscriber acknowledged everything.
        Best-effort ones have no acknowledgement to wait for: stay ``BEST_EFFORT_LINGER_S``,
        so the transport delivers their last messages before the process ends.
        """
        from rclpy.duration import Duration
        from rclpy.qos import ReliabilityPolicy

        deadline = time.monotonic() + timeout_s
        not_acked = []
        for name, pub in self._publishers.items():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                left = max(deadline - time.monotonic(), 0.0)
                if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                    not_acked.append(name)
        if any(pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE
               for pub in self._publishers.values()):
            time.sleep(BEST_EFFORT_LINGER_S)
        return not_acked

    def wait_for_subscribers(self, count: int, timeout_s: float) -> list[str]:
        """Wait (bounded) until every publisher has ``count`` subscriptions; returns those short."""
        deadline = time.monotonic() + timeout_s
        while True:
            short = [name for name, pub in self._publishers.items()
                     if pub.get_subscription_count() < count]
            if not short or time.monotonic() >= deadline or self._stop:
                return short
            time.sleep(0.05)

    def play(self, bags: Sequence[Path]) -> PlayStats:
        """Publish ``bags`` one after another (all of them again with ``loop``)."""
        if not self.stats.topics:
            self.prepare(bags)
        t0 = time.monotonic()
        try:
            while not self._stop:
                for bag in bags:
                    if self._stop:
                        break
                    self._play_one(Path(bag))
                self.stats.passes += 1
                if not self.loop:
                    break
        finally:
            self.stats.wall_s = time.monotonic() - t0
            if self.progress is not None and getattr(self.progress, 'isatty', lambda: False)():
                self.progress.write('\n')
        return self.stats

    def _play_one(self, bag: Path) -> None:
        stats = self.stats
        with _bag_reader(bag) as reader:
            first_ns = int(reader.start_time) + self.start_offset_ns
            end_ns = int(reader.end_time)
            connections = [c for c in reader.connections if c.topic in stats.topics]
            total_s = max(end_ns - first_ns, 0) / 1e9
            start_wall = time.monotonic()
            offset_ns = time.time_ns() - first_ns if self.restamp else 0
            try:
                self._publish_all(bag, reader.messages(connections=connections, start=first_ns),
                                  first_ns, total_s, start_wall, offset_ns)
            except BAG_READ_ERRORS as err:
                raise CFRecognitionError(
                    f'cannot read bag {bag} after {stats.published} published messages: {err} '
                    '(corrupt or truncated recording?)') from err
            stats.bag_s += total_s
            if self.progress is not None:
                self._show_progress(bag, total_s, total_s, final=True)

    def _publish_all(self, bag: Path, messages, first_ns: int, total_s: float,
                     start_wall: float, offset_ns: int) -> None:
        """Publish ``messages`` (rosbags' iterator) each at its due time."""
        stats = self.stats
        last_progress = 0.0
        for conn, log_ns, raw in messages:
            if self._stop:
                return
            plan = stats.topics[conn.topic]
            if plan.skipped_reason is not None:
                plan.skipped += 1
                stats.skipped += 1
                continue
            due = start_wall + (log_ns - first_ns) / 1e9 / self.rate
            while (remaining := due - time.monotonic()) > 0 and not self._stop:
                time.sleep(min(remaining, _MAX_SLEEP_S))
            late = time.monotonic() - due
            if late > LATE_S:
                stats.late += 1
            stats.max_late_s = max(stats.max_late_s, late)
            data = bytes(raw)
            if self.restamp and plan.has_header:
                try:
                    data = restamp_cdr(data, offset_ns)
                except ValueError:
                    stats.not_restamped += 1
            self._publishers[plan.out_name].publish(data)
            plan.published += 1
            stats.published += 1
            now = time.monotonic()
            if self.progress is not None and now - last_progress > 0.2:
                last_progress = now
                self._show_progress(bag, (log_ns - first_ns) / 1e9, total_s)

    def _show_progress(self, bag: Path, done_s: float, total_s: float,
                       final: bool = False) -> None:
        tty = getattr(self.progress, 'isatty', lambda: False)()
        if not tty and not final:
            return
        fraction = done_s / total_s if total_s > 0 else 1.0
        bar = '#' * int(round(30 * min(fraction, 1.0)))
        line = (f'playing {bag.name} [{bar:<30}] {done_s:7.2f} / {total_s:.2f} s '
                f'x{self.rate:g}, {self.stats.published} messages published'
                + (f', {self.stats.skipped} skipped' if self.stats.skipped else ''))
        self.progress.write(('\r' + line) if tty else line + '\n')
        self.progress.flush()


def format_summary(stats: PlayStats) -> str:
    """The end-of-play report: per topic published/skipped, late messages, wall time."""
    lines = [f'published {stats.published} messages in {stats.wall_s:.2f} s ({stats.passes} '
             f'pass(es), {stats.bag_s:.2f} s of recording); {stats.late} later than '
             f'{1000 * LATE_S:.0f} ms (worst {1000 * max(stats.max_late_s, 0.0):.1f} ms)']
    for plan in stats.topics.values():
        target = plan.name if plan.out_name == plan.name else f'{plan.name} -> {plan.out_name}'
        if plan.skipped_reason is None:
            lines.append(f'  {target} [{plan.msgtype}] {plan.published} messages, '
                         f'{plan.qos["reliability"]} {plan.qos["durability"]} depth '
                         f'{plan.qos["depth"]}')
    skipped = [p for p in stats.topics.values() if p.skipped_reason is not None]
    if skipped:
        lines.append(f'skipped {stats.skipped} messages of {len(skipped)} topic(s) whose type '
                     'cannot be published here:')
        lines += [f'  {p.name} [{p.msgtype}] {p.skipped} messages: {p.skipped_reason}'
                  for p in skipped]
    if stats.not_restamped:
        lines.append(f'{stats.not_restamped} messages kept their stamps (not plain CDR)')
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG',
                        help='rosbag2 recordings (played one after another)')
    parser.add_argument('--rate', type=positive_rate, default=1.0, metavar='FACTOR',
                        help='pace relative to the recording (default 1; 2 = twice as fast)')
    parser.add_argument('--loop', action='store_true', help='start over after the last bag')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--remap', action='append', metavar='FROM:=TO',
                        help='publish topic FROM as TO (repeatable)')
    parser.add_argument('--start-offset', type=_non_negative, default=0.0, metavar='S',
                        help='skip the first S seconds of each bag')
    parser.add_argument('--restamp', action='store_true',
                        help='shift header stamps so each bag starts at the wall-clock time '
                             'it is played (default: stamps as recorded)')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='before playing, wait until every played topic has N '
                             'subscribers (default 0: start at once)')
    parser.add_argument('--wait-timeout-s', type=_non_negative, default=10.0, metavar='S',
                        help='longest wait for subscribers; then play anyway (default 10)')
    parser.add_argument('--no-progress', action='store_true', help='no progress line')


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    import signal

    import rclpy

    out = out if out is not None else sys.stdout
    if args.wait_for_subscribers < 0:
        raise CFRecognitionError(f'--wait-for-subscribers must be >= 0, got '
                                 f'{args.wait_for_subscribers}')
    remaps = parse_remaps(args.remap)
    context = rclpy.context.Context()
    # args=[]: this command's own arguments are not ROS arguments (a FROM:=TO among them
    # would otherwise become a global remap rule)
    rclpy.init(args=[], context=context)
    player = None
    previous = signal.getsignal(signal.SIGTERM)
    try:
        player = Player(context, rate=args.rate, topics=args.topics, remaps=remaps,
                        start_offset_s=args.start_offset, restamp=args.restamp, loop=args.loop,
                        progress=None if args.no_progress else sys.stderr)
        signal.signal(signal.SIGTERM, lambda *_: player.stop())
        player.prepare(args.bags)
        if args.wait_for_subscribers:
            short = player.wait_for_subscribers(args.wait_for_subscribers, args.wait_timeout_s)
            if short:
                print(f'waited {args.wait_timeout_s:g} s: fewer than '
                      f'{args.wait_for_subscribers} subscriber(s) on {", ".join(short)}; '
                      'playing anyway', file=sys.stderr)
        try:
            player.play(args.bags)
            not_acked = player.flush()
            if not_acked:
                print(f'not every subscriber acknowledged the last messages of '
                      f'{", ".join(not_acked)}', file=sys.stderr)
        except KeyboardInterrupt:
            print('interrupted', file=sys.stderr)
        print(format_summary(player.stats), file=out)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if player is not None:
            player.destroy()
        rclpy.try_shutdown(context=context)
    return 0
