"""``recognizer``: live contact-formation recognition from the FRI wrench and pose streams.

Subscribes ``fri/wrench`` (geometry_msgs/WrenchStamped) and ``fri/pose`` (geometry_msgs/
PoseStamped) with a sensor-data QoS, pairs them by stamp (:mod:`cf_recognition.core.pairing`),
scores each paired sample against every CF of the model in ``model_path`` and publishes, once
per decided sample and all stamped with the input wrench's ``header.stamp``:

- ``~/contact_formation`` (std_msgs/String): the winning CF (``unknown`` if rejected), for
  ``ros2 topic echo`` (no stamp);
- ``~/contact_formation_stamped`` (sensor_msgs/JointState): the winner with its stamp:
  ``name`` = [CF], ``position`` = [its index in the model's labels, -1 for ``unknown``];
- ``~/posterior_values`` (sensor_msgs/JointState): p(CF | x) per CF (after smoothing if on):
  ``name`` = the model's CF labels, ``position`` = the values, in the same order;
- ``~/log_likelihood_values`` (sensor_msgs/JointState): log p(x | CF) per CF, as above;
- ``~/posterior`` and ``~/log_likelihoods`` (diagnostic_msgs/DiagnosticArray): the same
  values as text, one KeyValue per CF (key = CF label, value = '%.6g'); kept for one release
  beside the numeric topics.

JointState is the one message of the ROS 2 interfaces with a header, names and float64
arrays side by side, so every plot tool takes ``/recognizer/posterior_values/position[2]``
by field path (docs/ros.md, "Plotting the posterior"). Every ``diagnostics_period_s`` the
node publishes its health on ``/diagnostics``. ``~/reload_model`` (std_srvs/Trigger)
reloads the model file; so does setting ``model_path``.

The processing core (model engine, hot path, counters) is :mod:`cf_recognition.ros.recognition`,
the stand's pose :mod:`cf_recognition.ros.stand_pose`, the status
:mod:`cf_recognition.ros.recognizer_diagnostics`, the output publishers
:mod:`cf_recognition.ros.recognizer_outputs`, the parameters
:mod:`cf_recognition.ros.recognizer_params`; this module is the ROS plumbing around them:
life cycle, subscriptions, parameter changes, reloads, the stand's topic and wait.

A fixture-relative model (trained with the stand's pose) needs today's stand pose: the
``fixture_pose`` parameter (x, y, z, qx, qy, qz, qw in the pose frame) and/or the latched
``fixture_topic`` (geometry_msgs/PoseStamped, default ``sim/fixture_pose``); the latest of either
counts from the next sample on. If neither gives a pose within ``fixture_wait_s`` of
activation, the node assumes the training stand recorded in the model, says so once in its
log and in /diagnostics (WARN) and recognizes. With ``fixture_estimation`` the node registers
the stand online (:mod:`cf_recognition.core.registration`), publishes its estimate on
``~/fixture_estimate`` and uses it once locked (the configured pose, or the model's training
stand, until then).

Managed (``-p managed:=true``): a lifecycle node (rclpy.lifecycle) that starts
unconfigured; *configure* loads and validates the model (FAILURE with the reason logged if it
cannot, and the node stays unconfigured), *activate* subscribes to the inputs and publishes,
*deactivate* unsubscribes (nothing is published; the model is kept), *cleanup* drops the model.
Unmanaged (the default) it goes through configure and activate itself at start, so both modes
run the same code; only managed nodes offer the lifecycle services.

Run: ``ros2 run cf_recognition recognizer --ros-args -p model_path:=model.npz``
(or ``--params-file config/recognizer.yaml``).
"""
from __future__ import annotations

import faulthandler
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.pairing import STREAMS, PoseSampler, StampPairer
from cf_recognition.errors import CFRecognitionError, FeatureError
from cf_recognition.names import POSE_TOPIC, RECOGNIZER_NODE, WRENCH_TOPIC
from cf_recognition.ros.lifecycle import refuse_out_of_order
from cf_recognition.ros.node_params import Param, ParameterError, check_overrides
from cf_recognition.ros.params_files import warn_foreign_params_files
from cf_recognition.ros.recognition import (
    INVALID_NO_FIXTURE,
    INVALID_REASONS,
    INVALID_SCORE,
    LATENCY_WINDOW,
    Engine,
    SamplePath,
)
from cf_recognition.ros.recognizer_diagnostics import RateWindow, recognizer_status, report_counts
from cf_recognition.ros.recognizer_outputs import DecisionOutputs
from cf_recognition.ros.recognizer_params import (
    BY_NAME,
    ENGINE_PARAMETERS,
    MISSING_MODEL,
    PARAMETER_DEFAULTS,
    PARAMETERS,
    fixture_from_settings,
    validate_settings,
)
from cf_recognition.ros.signals import run_node
from cf_recognition.ros.stand_pose import PARAMETER, TOPIC, StandPose

__all__ = ['NODE_NAME', 'PARAMETERS', 'PARAMETER_DEFAULTS', 'INVALID_REASONS', 'INVALID_SCORE',
           'INVALID_NO_FIXTURE', 'LATENCY_WINDOW', 'MISSING_MODEL', 'Engine', 'ParameterError',
           'RecognizerNode', 'fixture_from_settings', 'main', 'validate_settings']

NODE_NAME = RECOGNIZER_NODE


class RecognizerNode(LifecycleNodeMixin, Node):
    """The recognizer: see the module docstring. ``kwargs`` go to ``rclpy.node.Node``.

    Its life is in four steps shared by both modes: ``_configure`` (model, hot path,
    outputs, reload service, diagnostics), ``_activate`` (input subscriptions),
    ``_deactivate`` and ``_cleanup``. Unmanaged, ``__init__`` runs the first two (and raises
    if configuring fails); managed, the lifecycle transitions run them.
    """

    def __init__(self, *, argv: list[str] | None = None, **kwargs) -> None:
        """``argv``: the command line whose ``--params-file`` files are checked for keys that
        miss this node (``main`` passes the process's)."""
        Node.__init__(self, NODE_NAME, **kwargs)
        warn_foreign_params_files(self, list(argv or []) + list(kwargs.get('cli_args') or []))
        for spec in PARAMETERS:
            _declare(self, spec)
        check_overrides(self)
        settings = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        settings['fixture_pose'] = tuple(settings['fixture_pose'])
        self.managed = bool(settings['managed'])
        validate_settings(settings, require_model=not self.managed)
        self._settings = settings
        self.sample_path: SamplePath | None = None
        self.stand: StandPose | None = None
        self._wrench_sub = self._pose_sub = None
        self._diag_timer = self._fixture_timer = None
        self.current_cf = ''
        self.outputs: DecisionOutputs | None = None
        self._fixture_sub = self._estimate_pub = None
        self.last_transition_error = ''
        # The inputs as resolved in this node's namespace (the diagnostics' hardware_id).
        self.wrench_topic = self.resolve_topic_name(WRENCH_TOPIC)
        self.pose_topic = self.resolve_topic_name(POSE_TOPIC)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=self.managed)
        refuse_out_of_order(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.managed:
            self.get_logger().info('managed: unconfigured, waiting for the configure transition')
        else:
            self._configure()
            self._activate()

    # ------------------------------------------------------------------------- life cycle
    def _configure(self) -> None:
        """Load and validate the model, build the hot path, create the outputs.

        Raises CFRecognitionError (ParameterError, ModelFileError) and leaves nothing behind.
        """
        settings = self._settings
        validate_settings(settings)
        engine = Engine.load(settings['model_path'], settings)
        stand = StandPose(fixture_from_settings(settings), settings['fixture_estimation'])
        stand.bind(engine)
        if not engine.fixture_relative and stand.configured is not None:
            self.get_logger().warning('fixture_pose is set, but the model takes the pose in the '
                                      'base frame (trained without a fixture): ignored')
        if stand.needed and stand.training_stand is None and not settings['fixture_topic']:
            raise ParameterError(
                f"model {engine.model_id} is fixture-relative (trained with the stand's pose) "
                'and records no training stand, but no fixture pose is configured: set '
                'fixture_pose (x, y, z, qx, qy, qz, qw), fixture_topic, or '
                'fixture_estimation:=true')
        self.stand = stand
        self.fixture_rejected = 0
        self.sample_path = SamplePath(settings, engine, self._on_decided, self._on_rejected)
        self._apply_fast_settings(settings)
        self.reloads = 0
        self.reload_failures = 0
        self.last_reload_error = ''
        self._stale_reported: tuple[str, ...] = ()
        self.rate_window = RateWindow(time.monotonic())

        self.outputs = DecisionOutputs(self, settings['publish_values'])
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._reload_srv = self.create_service(Trigger, '~/reload_model', self._on_reload)
        # the stand's pose is configuration, not a sample stream: read while inactive too
        if settings['fixture_topic']:
            self._fixture_sub = self.create_subscription(
                PoseStamped, settings['fixture_topic'], self._on_fixture, QoSProfile(
                    depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL))
        if stand.registration is not None:
            self._estimate_pub = self.create_publisher(PoseStamped, '~/fixture_estimate', 10)
        self._diag_timer = self.create_timer(settings['diagnostics_period_s'],
                                             self._publish_diagnostics)

    def _activate(self) -> None:
        """Subscribe to the inputs: from now on every paired sample is published."""
        settings = self._settings
        path = self.sample_path
        path.reset()            # nothing pairs or smooths across an inactive spell
        sensor_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=settings['qos_depth'],
                                reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE)
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._wrench_sub = self.create_subscription(WrenchStamped, WRENCH_TOPIC, path.on_wrench,
                                                    sensor_qos, event_callbacks=quiet, raw=True)
        self._pose_sub = self.create_subscription(PoseStamped, POSE_TOPIC, path.on_pose,
                                                  sensor_qos, event_callbacks=quiet, raw=True)
        engine = path.engine
        self.get_logger().info(
            f'recognizing {", ".join(engine.labels)} with model {engine.model_id} '
            f'from {engine.path}; inputs {self.wrench_topic}, {self.pose_topic}')
        self._start_fixture_wait()

    def _deactivate(self) -> None:
        """Unsubscribe: nothing more is processed or published; the model stays."""
        for sub in (self._wrench_sub, self._pose_sub):
            if sub is not None:
                self.destroy_subscription(sub)
        self._wrench_sub = self._pose_sub = None
        self._stop_fixture_wait()
        self.current_cf = ''

    def _cleanup(self) -> None:
        """Drop the model and the outputs (back to unconfigured)."""
        self._deactivate()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self.outputs is not None:   # the outputs exist (configure got that far)
            self.outputs.destroy()
            self.destroy_publisher(self._diag_pub)
            self.destroy_service(self._reload_srv)
            self.outputs = None
        if self._fixture_sub is not None:
            self.destroy_subscription(self._fixture_sub)
            self._fixture_sub = None
        if self._estimate_pub is not None:
            self.destroy_publisher(self._estimate_pub)
            self._estimate_pub = None
        self.stand = None
        self.sample_path = None

    @property
    def active(self) -> bool:
        """Subscribed to the inputs (unmanaged: always, once started)."""
        return self._wrench_sub is not None

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except CFRecognitionError as err:
            self._cleanup()
            self.last_transition_error = f'configure failed: {err}'
            self.get_logger().error(f'{self.last_transition_error}; still unconfigured')
            return TransitionCallbackReturn.FAILURE
        self.last_transition_error = ''
        self.get_logger().info(f'configured: model {self.engine.model_id} from '
                               f'{self.engine.path} ({", ".join(self.engine.labels)})')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self.get_logger().info(f'deactivated: not subscribed, model {self.engine.model_id} '
                               'kept')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self.get_logger().info('cleaned up: model dropped, unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------------------ outputs
    def _on_decided(self, engine: Engine, stamp_ns: int, label: str, wrench, position,
                    quaternion) -> None:
        """Publish one decision (the sample path calls it) and feed the registration."""
        self.outputs.publish(engine, stamp_ns, label)
        self.current_cf = label
        if self.stand.registration is not None:
            estimate = self.stand.add_sample(wrench, position, quaternion)
            if estimate is not None:
                self._publish_estimate(estimate)

    def _on_rejected(self, stream: int, reason: str, detail: str) -> None:
        count = self.sample_path.invalid[reason][stream]
        extra = f' {detail!r}' if detail else ''
        self.get_logger().warning(
            f'dropped a {STREAMS[stream]} message: {reason}{extra} '
            f'({count} so far; invalid total {self.invalid_total()})',
            throttle_duration_sec=self._warn_throttle_s)

    def _publish_estimate(self, estimate: FixturePose) -> None:
        if self._estimate_pub is None:   # a reload brought the first registration
            self._estimate_pub = self.create_publisher(PoseStamped, '~/fixture_estimate', 10)
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._settings['expected_pose_frame'] or 'base'
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = estimate.position_m
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = estimate.quaternion_xyzw
        self._estimate_pub.publish(msg)

    # ------------------------------------------------------------------------------ fixture
    @property
    def fixture_topic(self) -> str:
        """The fixture topic as resolved in this node's namespace ('' = none)."""
        topic = self._settings['fixture_topic']
        return self.resolve_topic_name(topic) if topic else ''

    def _start_fixture_wait(self) -> None:
        """A model that needs a stand pose and has none: wait ``fixture_wait_s`` for one
        (nothing to wait for without a fixture topic), then assume the training stand."""
        if self.stand is None or not self.stand.needed or self._fixture_timer is not None:
            return
        wait_s = self._settings['fixture_wait_s'] if self._settings['fixture_topic'] else 0.0
        if wait_s <= 0.0:
            self._fixture_wait_over()
            return
        self._fixture_timer = self.create_timer(wait_s, self._fixture_wait_over)

    def _stop_fixture_wait(self) -> None:
        if self._fixture_timer is not None:
            self.destroy_timer(self._fixture_timer)
            self._fixture_timer = None

    def _fixture_wait_over(self) -> None:
        self._stop_fixture_wait()
        stand = self.stand
        if stand is None or not stand.needed:
            return
        if stand.assume_training_stand():
            self._log_assumed_stand()
        else:
            self.get_logger().warning(
                f'{self.no_pose_reason()}, and model {self.engine.model_id} records no training '
                'stand: nothing is recognized until a pose arrives')

    def no_pose_reason(self) -> str:
        """Why there is no stand pose, in words."""
        if not self.fixture_topic:
            return 'no stand pose (fixture_pose empty, no fixture_topic)'
        return (f"no stand pose on {self.fixture_topic} or in fixture_pose within "
                f"{self._settings['fixture_wait_s']:g} s")

    def _log_assumed_stand(self) -> None:
        pose = ' '.join(f'{v:.6g}' for v in self.stand.training_stand.values)
        self.get_logger().warning(
            f'{self.no_pose_reason()}: assuming the training stand recorded in model '
            f'{self.engine.model_id} ({pose}); a pose that arrives later is used from the '
            'next sample on')

    def _on_fixture(self, msg: PoseStamped) -> None:
        """The latched fixture topic: checked, then used from the next sample on."""
        expected = self._settings['expected_pose_frame']
        frame = msg.header.frame_id
        p, q = msg.pose.position, msg.pose.orientation
        try:
            if expected and frame != expected:
                raise FeatureError(f'in frame {frame!r}, not the pose frame {expected!r}')
            fixture = FixturePose.from_values((p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                                              'fixture pose')
        except FeatureError as err:
            self.fixture_rejected += 1
            self.get_logger().warning(f'ignored a message on {self._fixture_sub.topic_name}: '
                                      f'{err} ({self.fixture_rejected} so far)',
                                      throttle_duration_sec=self._warn_throttle_s)
            return
        self.stand.set_configured(fixture, TOPIC)
        self._stop_fixture_wait()

    # ------------------------------------------------------------------- parameters, reload
    def _apply_fast_settings(self, settings: dict[str, Any]) -> None:
        """Copy the live-changeable settings the node reads per sample into attributes."""
        if self.outputs is not None:
            self.outputs.publish_values = settings['publish_values']
        self._warn_throttle_s = settings['warn_throttle_s'] or 1e-9
        if self.sample_path is not None:
            self.sample_path.apply_settings(settings)

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        """The one place where parameter changes are validated (and a new model loaded).

        A change is refused with the reason, and nothing changes, when the values do not
        check or the model cannot run with them (a new model_path that does not load, a
        smoothing or dwell time the model's pipeline refuses)."""
        settings = dict(self._settings)
        settings.update({p.name: p.value for p in params if p.name in BY_NAME})
        settings['fixture_pose'] = tuple(settings['fixture_pose'])
        changed = {name for name in settings if settings[name] != self._settings[name]}
        if self.sample_path is None:
            # Unconfigured (managed): nothing to rebuild; configure loads the model.
            try:
                validate_settings(settings, require_model=False)
            except CFRecognitionError as err:
                return SetParametersResult(successful=False, reason=str(err))
            self._settings = settings
            return SetParametersResult(successful=True)
        try:
            validate_settings(settings)
            engine = None
            if 'model_path' in changed:
                engine = Engine.load(settings['model_path'], settings)
                self.stand.bind(engine)
            elif changed & set(ENGINE_PARAMETERS):
                engine = self.engine.rebuilt(settings)
        except CFRecognitionError as err:
            if 'model_path' in changed:
                self._reload_failed(settings['model_path'], err)
            return SetParametersResult(successful=False, reason=str(err))
        previous, self._settings = self._settings, settings
        if settings['pairing'] != previous['pairing']:
            self.sample_path.use_pairing(settings)
            self.get_logger().info(f"pairing {previous['pairing']} -> {settings['pairing']}")
        self._apply_fast_settings(settings)
        if engine is not None and 'model_path' in changed:
            self._swap(engine)
        elif engine is not None:
            # Same model, new post-processing: not a reload (neither counted nor logged as one).
            self.stand.carry_over(engine)
            self.sample_path.engine = engine
            self.get_logger().info(f'model {engine.model_id} kept; ' + ', '.join(
                f'{name} {previous[name]!r} -> {settings[name]!r}'
                for name in ENGINE_PARAMETERS if name in changed))
        if 'fixture_pose' in changed and settings['fixture_pose']:
            self.stand.set_configured(fixture_from_settings(settings), PARAMETER)
            self._stop_fixture_wait()
        return SetParametersResult(successful=True)

    def _on_reload(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        path = self._settings['model_path']
        try:
            engine = Engine.load(path, self._settings)
            self.stand.bind(engine)
        except CFRecognitionError as err:
            self._reload_failed(path, err)
            response.success = False
            response.message = f'reload failed, still using model {self.engine.model_id}: {err}'
            return response
        self._swap(engine)
        response.success = True
        response.message = (f'loaded model {engine.model_id} ({", ".join(engine.labels)}) '
                            f'from {path}')
        return response

    def _swap(self, engine: Engine) -> None:
        """Put ``engine`` (already bound to the stand pose) in use from the next sample on."""
        old = self.engine
        self.sample_path.engine = engine
        self.reloads += 1
        self.last_reload_error = ''
        self.get_logger().info(f'model {old.model_id} -> {engine.model_id} from {engine.path} '
                               f'({", ".join(engine.labels)})')
        if self.stand.assuming_training_stand:
            self._log_assumed_stand()
        if self.active:
            self._start_fixture_wait()

    def _reload_failed(self, path: str, err: Exception) -> None:
        self.reload_failures += 1
        self.last_reload_error = f'{path}: {err}'
        self.get_logger().warning(f'model reload from {path} failed, keeping model '
                                  f'{self.engine.model_id}: {err}')

    # ------------------------------------------------------------ state read by tests, diag
    @property
    def engine(self) -> Engine | None:
        """The engine in use (model id, labels, ...); None while unconfigured."""
        return None if self.sample_path is None else self.sample_path.engine

    @property
    def pairer(self) -> StampPairer | PoseSampler:
        return self.sample_path.pairer

    @property
    def processed(self) -> int:
        return self.sample_path.processed

    @property
    def invalid(self) -> dict[str, list[int]]:
        """Dropped messages by reason: [wrench, pose]."""
        return self.sample_path.invalid

    def invalid_total(self) -> int:
        return self.sample_path.invalid_total()

    def latency_percentiles_ms(self) -> tuple[float, float]:
        return self.sample_path.latency_percentiles_ms()

    @property
    def fixture_source(self) -> str:
        return self.stand.source

    @property
    def settings(self) -> dict[str, Any]:
        """The parameter values in force (read-only use)."""
        return self._settings

    def stale_streams(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(stale, silent) input streams; none while inactive."""
        if not self.active:
            return (), ()
        return self.pairer.stale_streams(), self.pairer.silent_streams()

    def diagnostic_status(self) -> DiagnosticStatus:
        """The node's health as one DiagnosticStatus (what /diagnostics carries). Reads only:
        the rates are since the last published report."""
        return recognizer_status(self, time.monotonic())

    def _publish_diagnostics(self) -> None:
        now_s = time.monotonic()
        stale, _ = self.stale_streams()
        if stale != self._stale_reported and stale:
            ages = ', '.join(f'{name} silent for {self.pairer.seconds_since_last(s):.2f} s'
                             for s, name in enumerate(STREAMS) if name in stale)
            self.get_logger().warning(f'stale input, nothing published: {ages}')
        self._stale_reported = stale
        msg = DiagnosticArray(status=[recognizer_status(self, now_s)])
        self.rate_window.mark(now_s, report_counts(self.sample_path))
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)


def _declare(node: Node, spec: Param) -> None:
    """Declare one parameter; an empty-tuple default declares a double array, empty unless
    overridden (rclpy would type an empty list as a byte array)."""
    if spec.default == ():
        node.declare_parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, spec.descriptor())
        if not _is_initialized(node, spec.name):
            node.set_parameters([Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, [])])
        return
    node.declare_parameter(spec.name, spec.default, spec.descriptor())


def _is_initialized(node: Node, name: str) -> bool:
    from rclpy.exceptions import ParameterUninitializedException
    try:
        _ = node.get_parameter(name).value  # raises for a parameter declared without value
    except ParameterUninitializedException:
        return False
    return True


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run cf_recognition recognizer``; returns the exit status."""
    faulthandler.enable()  # a crash in the C layers below prints where Python was
    return run_node(lambda: RecognizerNode(argv=sys.argv if args is None else args),
                    'recognizer', args)

if __name__ == '__main__':
    sys.exit(main())
