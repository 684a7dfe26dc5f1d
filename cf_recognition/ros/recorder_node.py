"""``ros2 run cf_recognition recorder``: record the FRI-like streams to a rosbag2 (no ``ros2 bag``).

Subscribes with ``raw=True`` (rclpy hands over the CDR bytes it received, nothing is decoded)
and writes each message through ``bagio.BagWriter`` with its receive time on the node's clock
as the bag log time, so the trainer's zero-order hold of labels works on live recordings too.

Topics (parameter ``topics``, names relative to the node's namespace): by default the wrench,
pose and ground-truth CF streams, the stand's pose (``sim/fixture_pose``, latched), the
recognizer's outputs and ``/diagnostics``; a topic nobody publishes is simply absent from the
bag. Each topic is recorded with the QoS profiles its publishers offer (``offered_qos_profiles``
in metadata.yaml, as rosbag2 records them), and the metadata names the ROS distribution
(``ROS_DISTRO``, else jazzy). Entries ``name`` of a known topic or ``name:pkg/msg/Type`` are
subscribed at start; other names are subscribed once they appear in the ROS graph with one type.
Wrench and pose (parameter ``sensor_topics``) use a sensor-data QoS (best effort), the rest a
reliable one.

The bag is written into ``<output_path>.partial/`` and moved to ``<output_path>`` when it is
closed: on SIGINT or SIGTERM the node stops, closes the bag (nothing it received is lost) and
exits. What it received is written out at least every ``flush_period_s`` (a timer, and the
writer's own span rule, see :mod:`cf_recognition.io.bagio`), so after a SIGKILL, an OOM kill or
a power cut ``cf-recognition reindex <output_path>.partial`` rebuilds everything but the last
``flush_period_s``. A failed write (a full disk) is logged once as an error; the recorder then
drops and counts what arrives, keeps every message it flushed as a readable bag in
``<output_path>.partial/`` (its metadata.yaml lists exactly those), says so in its log and on
``/diagnostics`` (level ERROR) and, when stopped, exits with status 1.

Managed (``-p managed:=true``): a lifecycle node; *configure* checks the parameters (FAILURE
with the reason if they are bad), *activate* opens a bag and subscribes,
*deactivate* unsubscribes and closes the bag, so it is complete and readable while the node
waits. An activation never reopens an existing bag: when ``<output_path>`` exists (an earlier
activation's, or one left by another run) it records ``<output_path>_2``, ``_3``, ...
"""
from __future__ import annotations

import importlib
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.bagio import FLUSH_PERIOD_S, STORAGES, BagWriter
from cf_recognition.names import (
    CF_OUTPUT,
    FIXTURE_TOPIC,
    LABEL_TOPIC,
    LOG_LIKELIHOODS_OUTPUT,
    POSE_TOPIC,
    POSTERIOR_OUTPUT,
    RECOGNIZER_NODE,
    WRENCH_TOPIC,
)
from cf_recognition.ros.diagnostics import diagnostic_name
from cf_recognition.ros.lifecycle import refuse_out_of_order
from cf_recognition.ros.node_params import check_overrides, init_rclpy
from cf_recognition.ros.params_files import warn_foreign_params_files
from cf_recognition.ros.signals import StopOnSignal, spin_until_stopped

#: types of the topics this package knows (relative names, docs/architecture.md, "Topics and names")
KNOWN_TOPIC_TYPES = {
    WRENCH_TOPIC: 'geometry_msgs/msg/WrenchStamped',
    POSE_TOPIC: 'geometry_msgs/msg/PoseStamped',
    LABEL_TOPIC: 'std_msgs/msg/String',
    FIXTURE_TOPIC: 'geometry_msgs/msg/PoseStamped',
    f'{RECOGNIZER_NODE}/{CF_OUTPUT}': 'std_msgs/msg/String',
    f'{RECOGNIZER_NODE}/{POSTERIOR_OUTPUT}': 'diagnostic_msgs/msg/DiagnosticArray',
    f'{RECOGNIZER_NODE}/{LOG_LIKELIHOODS_OUTPUT}': 'diagnostic_msgs/msg/DiagnosticArray',
}
#: the ROS-wide status topic (absolute: diagnostic_updater publishes there in any namespace)
DIAGNOSTICS_TOPIC = '/diagnostics'
KNOWN_TOPIC_TYPES[DIAGNOSTICS_TOPIC.lstrip('/')] = 'diagnostic_msgs/msg/DiagnosticArray'
DEFAULT_TOPICS = [name for name in KNOWN_TOPIC_TYPES if name != DIAGNOSTICS_TOPIC.lstrip('/')] \
    + [DIAGNOSTICS_TOPIC]
DEFAULT_SENSOR_TOPICS = [WRENCH_TOPIC, POSE_TOPIC]
#: topics published once and latched (transient local): subscribed the same way, so a recorder
#: started after the publisher still gets the last message
LATCHED_TOPICS = {FIXTURE_TOPIC}

#: period of the recorder's /diagnostics status (s)
DIAGNOSTICS_PERIOD_S = 1.0


def _qos_time(duration) -> QosTime:
    """A QoS duration as rosbag2 records it (infinite: the largest sec and nsec)."""
    ns = int(duration.nanoseconds)
    if ns < 0 or ns >= 2**63 - 1 or ns // 1_000_000_000 > 2**31 - 1:
        return QosTime(2**31 - 1, 2**32 - 1)
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec, nsec)


def recorded_qos(profile) -> Qos:
    """An rclpy QoSProfile (a publisher's, from the graph) as a rosbags Qos (metadata.yaml's
    ``offered_qos_profiles`` entry, as rosbag2 records it)."""
    def member(enum, policy):
        return getattr(enum, policy.name, enum.UNKNOWN)

    return Qos(member(QosHistory, profile.history), int(profile.depth),
               member(QosReliability, profile.reliability),
               member(QosDurability, profile.durability), _qos_time(profile.deadline),
               _qos_time(profile.lifespan), member(QosLiveliness, profile.liveliness),
               _qos_time(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type`` (ValueError if unknown)."""
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise ValueError(f'message type {msgtype!r} is not of the form pkg/msg/Type')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as err:
        raise ValueError(f'message type {msgtype!r} is not installed: {err}') from err


class RecorderNode(LifecycleNodeMixin, Node):
    """Writes every message of the configured topics to one rosbag2 (one per activation).

    ``argv``: the command line whose ``--params-file`` files are checked for keys that miss
    this node (``main`` passes the process's).
    """

    def __init__(self, *, argv: list[str] | None = None, **kwargs):
        Node.__init__(self, 'recorder', **kwargs)
        warn_foreign_params_files(self, list(argv or []) + list(kwargs.get('cli_args') or []))
        self.declare_parameter('output_path', '', ParameterDescriptor(
            description='bag directory to create (empty: cf_recording_<UTC time> in the '
                        'working directory); must not exist', read_only=True))
        self.declare_parameter('storage', 'mcap', ParameterDescriptor(
            description=f'rosbag2 storage: one of {sorted(STORAGES)}', read_only=True))
        self.declare_parameter('topics', DEFAULT_TOPICS, ParameterDescriptor(
            description='topics to record: name (known or discovered type) or name:pkg/msg/Type',
            read_only=True))
        self.declare_parameter('sensor_topics', DEFAULT_SENSOR_TOPICS, ParameterDescriptor(
            description='topics subscribed with a sensor-data (best-effort) QoS', read_only=True))
        self.declare_parameter('queue_depth', 100, ParameterDescriptor(
            description='subscription history depth (messages)', read_only=True))
        self.declare_parameter('discovery_period_s', 1.0, ParameterDescriptor(
            description='how often to look for topics of unknown type in the graph',
            read_only=True))
        self.declare_parameter('managed', False, ParameterDescriptor(
            description='run as a managed (lifecycle) node: a bag per activation, closed on '
                        'deactivate', read_only=True))
        self.declare_parameter('flush_period_s', FLUSH_PERIOD_S, ParameterDescriptor(
            description='longest time a received message stays in memory before it is '
                        'written out (what a SIGKILL can lose)', read_only=True))
        check_overrides(self)
        self.add_on_set_parameters_callback(self._refuse_changes)
        self.managed = bool(self.get_parameter('managed').value)
        self._config: dict | None = None
        self._writer: BagWriter | None = None
        self._activations = 0
        self.message_counts: dict[str, int] = {}
        self.write_errors = 0
        self._recorded: dict[str, object] = {}  # resolved topic -> subscription
        self._pending: list[str] = []
        self._discovery_timer = None
        self.output_path: Path | None = None
        self.last_transition_error = ''
        LifecycleNodeMixin.__init__(self, enable_communication_interface=self.managed)
        refuse_out_of_order(self)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        if self.managed:
            self.get_logger().info('managed: unconfigured, waiting for the configure transition')
        else:
            self._config = self._validated_parameters()
            self._start_bag()

    # ------------------------------------------------------------------------- life cycle
    def _start_bag(self) -> None:
        """Open a bag and subscribe to the topics (an activation)."""
        path = self._config['output_path']
        if self.managed:  # never the bag of an earlier activation
            path = _free_path(path)
        self.message_counts = {}
        self._recorded = {}
        self._pending = []
        self._writer = BagWriter(path, storage=self._config['storage'],
                                 flush_period_s=self._config['flush_period_s'])
        self.output_path = self._writer.path
        self._activations += 1
        try:
            for name, msgtype in self._config['topics']:
                if msgtype is None:
                    self._pending.append(name)
                else:
                    self._subscribe(name, msgtype)
        except BaseException:
            self._writer.abort()
            raise
        self._flush_timer = self.create_timer(self._config['flush_period_s'], self._flush)
        self._discovery_timer = None
        if self._pending:
            self._discovery_timer = self.create_timer(self._config['discovery_period_s'],
                                                      self._discover)
        self.get_logger().info(f'recording {len(self._config["topics"])} topic(s) to '
                               f'{self.output_path} ({self._config["storage"]})')

    def _stop_bag(self) -> None:
        """Unsubscribe and close the bag (a deactivation)."""
        for name in ('_discovery_timer', '_flush_timer'):
            timer = getattr(self, name, None)
            if timer is not None:
                self.destroy_timer(timer)
                setattr(self, name, None)
        for sub in self._recorded.values():
            self.destroy_subscription(sub)
        self._recorded = {}
        self._pending = []
        try:
            self.close()
        except CFRecognitionError as err:  # a failed write: the bag so far stays .partial
            self.get_logger().error(str(err))

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._config = self._validated_parameters()
        except ValueError as err:
            self.last_transition_error = f'configure failed: {err}'
            self.get_logger().error(f'{self.last_transition_error}; still unconfigured')
            return TransitionCallbackReturn.FAILURE
        self.last_transition_error = ''
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._start_bag()
        except (OSError, ValueError, CFRecognitionError) as err:
            self.last_transition_error = f'activate failed: {err}'
            self.get_logger().error(f'{self.last_transition_error}; still inactive')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_bag()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._config = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_bag()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_bag()
        self._config = None
        return TransitionCallbackReturn.SUCCESS

    def _refuse_changes(self, parameters) -> SetParametersResult:
        names = ', '.join(p.name for p in parameters)
        return SetParametersResult(successful=False,
                                   reason=f'{names}: the recorder reads its parameters at start')

    def _validated_parameters(self) -> dict:
        """All parameters, checked in one place (ValueError names the bad one)."""
        get = self.get_parameter
        storage = get('storage').value
        if storage not in STORAGES:
            raise ValueError(f'storage {storage!r}: use one of {sorted(STORAGES)}')
        output_path = get('output_path').value or datetime.now(UTC).strftime(
            'cf_recording_%Y%m%d_%H%M%S')
        if Path(output_path).exists() and not self.managed:
            raise ValueError(f'output_path {output_path} exists: choose another or remove it')
        depth = int(get('queue_depth').value)
        if depth < 1:
            raise ValueError(f'queue_depth must be >= 1, got {depth}')
        period_s = float(get('discovery_period_s').value)
        if not period_s > 0:
            raise ValueError(f'discovery_period_s must be > 0, got {period_s}')
        flush_s = float(get('flush_period_s').value)
        if not 0 < flush_s <= 60:
            raise ValueError(f'flush_period_s must be in (0, 60], got {flush_s}')
        topics = []
        for entry in get('topics').value:
            name, _, msgtype = str(entry).partition(':')
            name = name.strip()
            if not name:
                raise ValueError(f'topics: empty topic name in {entry!r}')
            msgtype = msgtype.strip() or KNOWN_TOPIC_TYPES.get(name.lstrip('/'))
            if msgtype is not None:
                message_class(msgtype)
            topics.append((name, msgtype))
        if not topics:
            raise ValueError('topics is empty: nothing to record')
        sensor = {str(n).lstrip('/') for n in get('sensor_topics').value}
        return {'storage': storage, 'output_path': output_path, 'queue_depth': depth,
                'discovery_period_s': period_s, 'flush_period_s': flush_s, 'topics': topics,
                'sensor_topics': sensor}

    def _qos(self, name: str) -> QoSProfile:
        sensor = name.lstrip('/') in self._config['sensor_topics']
        latched = name.lstrip('/') in LATCHED_TOPICS
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self._config['queue_depth'],
            reliability=ReliabilityPolicy.BEST_EFFORT if sensor else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _subscribe(self, name: str, msgtype: str) -> None:
        topic = self.resolve_topic_name(name)
        self._recorded[topic] = self.create_subscription(
            message_class(msgtype), name,
            lambda cdr, topic=topic, msgtype=msgtype: self._on_message(topic, msgtype, cdr),
            self._qos(name), raw=True)
        self.message_counts.setdefault(topic, 0)

    def _discover(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        for name in list(self._pending):
            resolved = self.resolve_topic_name(name)
            types = graph.get(resolved, [])
            if len(types) == 1:
                self._pending.remove(name)
                self._subscribe(name, types[0])
                self.get_logger().info(f'found {resolved} [{types[0]}]: recording it')
            elif len(types) > 1:
                self.get_logger().warning(
                    f'{resolved} has several types {types}: give one as {name}:pkg/msg/Type',
                    throttle_duration_sec=30.0)
        if not self._pending and self._discovery_timer is not None:
            self._discovery_timer.cancel()

    def _on_message(self, topic: str, msgtype: str, cdr: bytes) -> None:
        if self._writer is None or self._writer.closed:
            return
        qos = () if self.message_counts[topic] else self._offered_qos(topic)
        try:
            self._writer.write(topic, msgtype, self.get_clock().now().nanoseconds, cdr,
                               qos=qos)
        except (OSError, CFRecognitionError) as err:
            self._write_failed(topic, err)
            return
        self.message_counts[topic] += 1
        if self.message_counts[topic] == 1:
            self.get_logger().info(f'first message on {topic}')

    def _offered_qos(self, topic: str) -> list[Qos]:
        """The QoS profiles the topic's publishers offer (the graph's view when its first
        message arrives): what the bag records and a player offers it with again."""
        try:
            return [recorded_qos(info.qos_profile)
                    for info in self.get_publishers_info_by_topic(topic)]
        except Exception as err:  # noqa: BLE001 - a graph query must not lose the message
            self.get_logger().warning(f'cannot read the QoS of the publishers of {topic}: '
                                      f'{err}; recorded without it', throttle_duration_sec=30.0)
            return []

    def _flush(self) -> None:
        """Write out what arrived since the last flush (a stream that stopped included)."""
        writer = self._writer
        if writer is None or writer.closed or writer.failure is not None:
            return
        try:
            self._writer.flush()
        except (OSError, CFRecognitionError) as err:
            self._write_failed('', err)

    def diagnostic_status(self) -> DiagnosticStatus:
        """The recording's health: OK while it records, ERROR once a write failed (what was
        kept and where), as one DiagnosticStatus for /diagnostics."""
        writer = self._writer
        failure = writer.failure if writer is not None else None
        if failure is not None:
            level, message = DiagnosticStatus.ERROR, f'recording stopped: {failure}'
        elif writer is None or writer.closed:
            level, message = DiagnosticStatus.OK, 'not recording'
        else:
            level, message = DiagnosticStatus.OK, 'recording'
        values = {'output_path': str(self.output_path or ''),
                  'storage': str((self._config or {}).get('storage', '')),
                  'messages': str(self.total_messages),
                  'flushed': str(writer.flushed if writer is not None else 0),
                  'dropped': str(self.write_errors)}
        return DiagnosticStatus(level=level, name=diagnostic_name(self, 'recording'),
                                message=message, hardware_id=str(self.output_path or ''),
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def _publish_diagnostics(self) -> None:
        if self.context.ok():
            self._diag_pub.publish(DiagnosticArray(status=[self.diagnostic_status()]))

    def _write_failed(self, topic: str, err: Exception) -> None:
        """The first failure is an error in full; later drops are counted, warned throttled."""
        self.write_errors += 1
        if self.write_errors == 1:
            writer = self._writer
            if writer is not None and writer.failure is not None and not writer.closed:
                # finish now: the flushed messages become a readable bag under the .partial
                # name at once, and the error below says so
                try:
                    writer.close()
                except CFRecognitionError as failure:
                    err = failure
            self.get_logger().error(str(err))
            self._publish_diagnostics()
        else:
            self.get_logger().warning(
                f'recording stopped ({self._writer.failure or err}): dropped '
                f'{self.write_errors} message(s) so far{" on " + topic if topic else ""}',
                throttle_duration_sec=5.0)

    @property
    def total_messages(self) -> int:
        """Messages written so far, all topics."""
        return sum(self.message_counts.values())

    def close(self) -> Path | None:
        """Close the bag (idempotent); returns its path (None: no bag was ever opened).

        Raises the writer's DatasetError if a write failed (the bag so far is then left in
        ``<output_path>.partial/``).
        """
        if self._writer is None:
            return None
        if not self._writer.closed:
            # After SIGINT/SIGTERM the context is shut down and the node's logger cannot reach
            # /rosout any more: log through a logger of no node then.
            logger = self.get_logger() if self.context.ok() else \
                rclpy.logging.get_logger('cf_recognition.recorder')
            path = self._writer.close()
            counts = ', '.join(f'{t}: {n}' for t, n in sorted(self.message_counts.items()))
            logger.info(f'closed {path}: {counts}')
        elif self._writer.failure is not None:
            raise self._writer.failure
        return self._writer.path


def _free_path(path: str) -> str:
    """``path``, or ``path_2``, ``path_3``, ... : the first that does not exist yet."""
    candidate, k = path, 1
    while Path(candidate).exists() or Path(f'{candidate}.partial').exists():
        k += 1
        candidate = f'{path}_{k}'
    return candidate


def _drain(executor: SingleThreadedExecutor, node: RecorderNode, max_s: float = 0.5) -> None:
    """Write what has already arrived in the subscriptions' queues before the bag closes."""
    deadline = time.monotonic() + max_s
    while rclpy.ok() and time.monotonic() < deadline:
        before = node.total_messages
        executor.spin_once(timeout_sec=0.02)
        if node.total_messages == before:
            return


def main(args=None) -> int:
    """Run the recorder until SIGINT/SIGTERM, then close the bag cleanly.

    The two signals set a flag the spin loop polls (``cf_recognition.ros.signals``) instead
    of going through rclpy's handlers: with those, a SIGTERM now and then left the process
    waiting in the executor, never reaching the code that closes the bag.
    """
    try:
        init_rclpy(args, signal_handler_options=SignalHandlerOptions.NO)
    except CFRecognitionError as err:
        sys.stderr.write(f'recorder: error: {err}\n')
        return 2
    node = None
    status = 0
    with StopOnSignal() as stop:
        try:
            node = RecorderNode(argv=sys.argv if args is None else args)
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            spin_until_stopped(executor, stop)
            _drain(executor, node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (ValueError, CFRecognitionError) as err:
            # Bad parameters or an output that exists: say so, exit non-zero.
            logger = (node.get_logger() if node is not None
                      else rclpy.logging.get_logger('recorder'))
            logger.error(str(err))
            status = 1
        finally:
            if node is not None:
                try:
                    node.close()
                except CFRecognitionError as err:
                    rclpy.logging.get_logger('cf_recognition.recorder').error(str(err))
                    status = 1
                node.destroy_node()
            rclpy.try_shutdown()
    return status

if __name__ == '__main__':
    raise SystemExit(main())
