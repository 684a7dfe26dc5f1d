"""``lwr_sim``: the cube-in-corner simulator in real time, publishing FRI-like streams.

A wall-clock timer at the faster of ``wrench_rate_hz`` and ``pose_rate_hz`` x
``realtime_factor`` steps the pure simulator (:class:`cf_sim_bridge.sim.LwrCornerSim`) by one
sample and publishes, in this order, what is due at that sample
(:class:`cf_sim_bridge.streams.StreamTiming`):

- ``sim/contact_formation`` (std_msgs/String): the ground-truth CF — first, so a recorder's or
  recognizer's zero-order hold gives the wrench and pose of the same tick this label;
- ``fri/wrench`` (geometry_msgs/WrenchStamped, frame ``wrench_frame_id``): estimated external
  wrench at the tool, in the tool frame;
- ``fri/pose`` (geometry_msgs/PoseStamped, frame ``pose_frame_id``): measured tool pose;
- ``sim/true_wrench`` (geometry_msgs/WrenchStamped, frame ``wrench_frame_id``): the true
  contact + hand wrench that ``fri/wrench`` estimates (ground truth, like the label).

``fri_model`` ('' = the task's; 'torque' or 'ideal') says how the FRI measures
(``cf_sim_bridge.fri_torque``). A sample whose wrench estimate is not finite publishes no
``fri/wrench`` (pose, label and true wrench still go out): it is counted, warned about
(throttled) and reported as ``wrench_dropped`` in the diagnostics.

With the defaults (100/100 Hz, ``independent_stamps`` false) this is the FRI: every sample
publishes all three, and wrench and pose carry one header stamp.

Stamps and schedule. Each run is anchored at its first sample: sample k is stamped with the
node's clock at the anchor plus its simulated time (k sample periods), and is due on the
monotonic clock at the anchor plus k timer periods. A tick publishes the samples due by then:
one normally, the ones a late tick missed (at most ``MAX_BURST``), none if the timer fired
early. A machine too slow for the rate falls behind: its samples keep their stamps on the
simulated time grid (a wall-clock gap is never passed off as samples), and ``/diagnostics``
warns with the achieved rate and how far the samples lag their schedule (``behind_s``).

Other rates model a wrist F/T sensor and a pose from joint states (``wrench_rate_hz`` 1000,
``pose_rate_hz`` 250, say); ``independent_stamps`` puts each stream on its own clock
(``wrench_stamp_offset_s``, ``pose_stamp_offset_s``, per-message ``stamp_jitter_s`` up to
1 ms). The label goes with every wrench. All topic names are relative (a namespace moves
them). Every ``diagnostics_period_s`` the node publishes
``/diagnostics`` (diagnostic_msgs/DiagnosticArray) with the achieved rate (samples per second
of the clock), the nominal one, ``behind_s``, the tick-interval jitter (p50/p99 of |interval -
period|) over that period, sample count and the current CF.
Starting the next run of a looped task (loading the scene) is a gap between two runs; the
next run's schedule starts after it.
At the end of the task it either starts the next run
(``end_of_task: loop``, seed + 1 each time, like one more demonstration) or stops publishing
(``stop``).

Run: ``ros2 run cf_recognition lwr_sim --ros-args --params-file config/lwr_sim.yaml``
(or ``-p task:=B -p seed:=3``).
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from cf_recognition.errors import CFRecognitionError
from cf_recognition.names import (
    FIXTURE_TOPIC,
    LABEL_TOPIC,
    POSE_FRAME,
    POSE_TOPIC,
    WRENCH_FRAME,
    WRENCH_TOPIC,
)
from cf_recognition.ros.diagnostics import diagnostic_name, stream_id
from cf_recognition.ros.node_params import (
    Param,
    ParameterError,
    check_overrides,
    check_settings,
)
from cf_recognition.ros.params_files import warn_foreign_params_files
from cf_recognition.ros.signals import run_node
from cf_sim_bridge.fri_torque import FRI_MODELS
from cf_sim_bridge.sim import LwrCornerSim
from cf_sim_bridge.streams import PHYSICS_HZ, STAMP_STREAM, StreamSettings, StreamTiming, control_hz
from cf_sim_bridge.tasks import MOTIONS, load_task

NODE_NAME = 'lwr_sim'
TRUE_WRENCH_TOPIC = 'sim/true_wrench'
END_OF_TASK_CHOICES = ('loop', 'stop')
#: the most samples one timer tick runs to catch up with its schedule after a late tick
MAX_BURST = 5
#: the achieved rate may fall this far below the nominal one before the status warns
RATE_TOLERANCE = 0.01
#: ... and the samples may lag their schedule by this much (s)
MAX_BEHIND_S = 0.05



#: every parameter of the node; config/lwr_sim.yaml carries the same defaults
PARAMETERS: tuple[Param, ...] = (
    Param('task', 'A', "Task to run: a shipped task ('A', 'B', 'short') or a task YAML path.",
          read_only=True),
    Param('seed', 0, 'Seed of the first run (variation and sensor noise); run k uses seed + k.',
          read_only=True),
    Param('wrench_rate_hz', 100.0, 'Rate of fri/wrench (and of the label) (Hz). The faster '
          'of the two rates is the simulation sample rate (one timer tick each) and must '
          f'divide the {PHYSICS_HZ:g} Hz physics rate; the slower must divide it.',
          read_only=True, range=(1.0, PHYSICS_HZ)),
    Param('pose_rate_hz', 100.0, 'Rate of fri/pose (Hz); see wrench_rate_hz.', read_only=True,
          range=(1.0, PHYSICS_HZ)),
    Param('independent_stamps', False, 'Stamp wrench and pose each by its own clock (true '
          'time + offset + jitter) instead of one stamp per tick.', read_only=True),
    Param('wrench_stamp_offset_s', 0.0, 'independent_stamps: constant offset of the wrench '
          'clock (s).', read_only=True, range=(-0.1, 0.1)),
    Param('pose_stamp_offset_s', 0.0, 'independent_stamps: constant offset of the pose clock '
          '(s).', read_only=True, range=(-0.1, 0.1)),
    Param('stamp_jitter_s', 0.0, 'independent_stamps: per-message stamp jitter, uniform in '
          '+-this (s).', read_only=True, range=(0.0, 0.001)),
    Param('realtime_factor', 1.0, 'Simulated time per wall-clock time: the timer runs at '
          'the sample rate x realtime_factor.', read_only=True, range=(0.01, 20.0)),
    Param('end_of_task', 'loop', "At the end of the task: 'loop' (next run, seed + 1) or "
          "'stop' (stop publishing).", choices=END_OF_TASK_CHOICES),
    Param('fri_model', '', "How the FRI measures: '' (the task's), 'torque' (wrench from joint "
          "torques, pose from encoders) or 'ideal' (true values + noise).", read_only=True),
    Param('motion', '', "Who drives the run: '' (the task's), 'programmed' (the robot runs "
          "the script) or 'guided' (an operator demonstrates it by hand).", read_only=True),
    Param('wrench_frame_id', WRENCH_FRAME, 'header.frame_id of fri/wrench.'),
    Param('pose_frame_id', POSE_FRAME, 'header.frame_id of fri/pose.'),
    Param('diagnostics_period_s', 1.0, 'Period of the /diagnostics status (s).',
          read_only=True, range=(0.05, 60.0)),
    Param('wait_for_subscribers', 0, 'Hold the task at its start until fri/wrench has this many '
          'subscribers (0: start at once), so that the first samples are not published '
          'before DDS discovery has matched the recorder and recognizer.', read_only=True,
          range=(0, 100)),
    Param('wait_timeout_s', 30.0, 'Start anyway (with a warning) after waiting this long for '
          'subscribers (s).', read_only=True, range=(0.0, 3600.0)),
)


def validate_settings(settings: dict[str, Any]) -> None:
    """Check a complete set of parameter values; raise ParameterError naming the bad one."""
    check_settings(PARAMETERS, settings)
    streams = stream_settings(settings)
    try:
        streams.check()
    except ValueError as err:
        raise ParameterError(str(err)) from None
    if settings['fri_model'] not in ('', *FRI_MODELS):
        raise ParameterError(f"fri_model={settings['fri_model']!r} is not one of "
                             f"'' (the task's), {', '.join(FRI_MODELS)}")
    if settings['motion'] not in ('', *MOTIONS):
        raise ParameterError(f"motion={settings['motion']!r} is not one of "
                             f"'' (the task's), {', '.join(MOTIONS)}")
    if settings['seed'] < 0:
        raise ParameterError(f"seed={settings['seed']} is negative: use a seed >= 0")
    for key in ('wrench_frame_id', 'pose_frame_id'):
        if not settings[key]:
            raise ParameterError(f'{key} is empty: give a frame id')
    load_task(settings['task'])        # TaskError names the shipped tasks


def stream_settings(settings: dict[str, Any]) -> StreamSettings:
    """The stream rates and clocks of a set of node parameters."""
    return StreamSettings(settings['wrench_rate_hz'], settings['pose_rate_hz'],
                          settings['independent_stamps'], settings['wrench_stamp_offset_s'],
                          settings['pose_stamp_offset_s'], settings['stamp_jitter_s'])


class LwrSimNode(Node):
    """The simulator node: see the module docstring. ``kwargs`` go to ``rclpy.node.Node``."""

    def __init__(self, *, argv: list[str] | None = None, **kwargs) -> None:
        """``argv``: the command line whose ``--params-file`` files are checked for keys that
        miss this node (``main`` passes the process's)."""
        super().__init__(NODE_NAME, **kwargs)
        warn_foreign_params_files(self, list(argv or []) + list(kwargs.get('cli_args') or []))
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
        check_overrides(self)
        settings = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        validate_settings(settings)
        self._settings = settings
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._label_pub = self.create_publisher(String, LABEL_TOPIC, 10)
        self._wrench_pub = self.create_publisher(WrenchStamped, WRENCH_TOPIC, 10)
        self._pose_pub = self.create_publisher(PoseStamped, POSE_TOPIC, 10)
        self._true_pub = self.create_publisher(WrenchStamped, TRUE_WRENCH_TOPIC, 10)
        self._true_msg = WrenchStamped()
        self.dropped_wrench = 0
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # the stand's pose: latched, so a recognizer or recorder started later still gets it
        self._fixture_pub = self.create_publisher(PoseStamped, FIXTURE_TOPIC, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._label_msg, self._wrench_msg, self._pose_msg = String(), WrenchStamped(), PoseStamped()

        self.run_index = 0
        self.sim = self._new_sim()
        self._publish_fixture()
        self.samples = 0
        self.current_cf = ''
        self.finished = False
        self._intervals_s: list[float] = []      # tick intervals since the last report
        self._last_tick_s: float | None = None
        self._samples_at_report = 0
        self._report_s = time.monotonic()
        self._streams = stream_settings(settings)
        self._timing = StreamTiming(self._streams,
                                    np.random.default_rng([settings['seed'], STAMP_STREAM]))
        period_s = 1.0 / (self._streams.base_rate_hz * settings['realtime_factor'])
        self._period_s = period_s
        # the current run's schedule (``_anchor``): its start on the monotonic clock, the
        # stamp of its sample 0 minus one sample period, the samples it has published
        self._origin_s: float | None = None
        self._origin_ns = 0
        self._run_samples = 0
        self._waiting_since_s: float | None = (time.monotonic()
                                              if settings['wait_for_subscribers'] > 0 else None)
        self._timer = self.create_timer(period_s, self._tick)
        self._diag_timer = self.create_timer(settings['diagnostics_period_s'], self._report)
        self.get_logger().info(
            f"task {settings['task']} seed {settings['seed']}: {self.sim.duration_s:.1f} s per "
            f'run; wrench {self._streams.wrench_rate_hz:g} Hz, pose '
            f'{self._streams.pose_rate_hz:g} Hz'
            f"{', independent stamps' if self._streams.independent_stamps else ''} x "
            f"{settings['realtime_factor']:g}")

    def _new_sim(self) -> LwrCornerSim:
        s = self._settings
        sample_hz = stream_settings(s).base_rate_hz
        return LwrCornerSim(s['task'], s['seed'] + self.run_index, sample_hz=sample_hz,
                            control_hz=control_hz(sample_hz), fri_model=s['fri_model'] or None,
                            motion=s['motion'] or None)

    def _publish_fixture(self) -> None:
        f = self._published_fixture = self.sim.fixture
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._settings['pose_frame_id']
        pos, ori = msg.pose.position, msg.pose.orientation
        pos.x, pos.y, pos.z = f.position_m
        ori.x, ori.y, ori.z, ori.w = f.quaternion_xyzw
        self._fixture_pub.publish(msg)

    def _on_set_parameters(self, params) -> SetParametersResult:
        settings = dict(self._settings)
        for p in params:
            if p.name in settings:
                settings[p.name] = p.value
        try:
            validate_settings(settings)
        except CFRecognitionError as err:
            return SetParametersResult(successful=False, reason=str(err))
        self._settings = settings
        return SetParametersResult(successful=True)

    def _still_waiting(self, now_s: float) -> bool:
        """True while the task is held at its start for subscribers to be matched."""
        wanted = self._settings['wait_for_subscribers']
        matched = self._wrench_pub.get_subscription_count()
        if matched >= wanted:
            self.get_logger().info(f'{matched} subscriber(s) on {WRENCH_TOPIC}: starting')
        elif now_s - self._waiting_since_s > self._settings['wait_timeout_s']:
            self.get_logger().warning(
                f'only {matched} of {wanted} subscriber(s) on {WRENCH_TOPIC} after '
                f"{self._settings['wait_timeout_s']:g} s: starting anyway")
        else:
            return True
        self._waiting_since_s = None
        return False

    def _tick(self) -> None:
        now_s = time.monotonic()
        if self._waiting_since_s is not None and self._still_waiting(now_s):
            return
        if self._last_tick_s is not None:
            self._intervals_s.append(now_s - self._last_tick_s)
        self._last_tick_s = now_s
        if self._origin_s is None:
            self._anchor(now_s)
        # the samples the schedule asks for by now: normally one; after a late tick the ones
        # it missed (at most MAX_BURST at once); none when the timer fired early
        due = int(round((now_s - self._origin_s) / self._period_s)) + 1 - self._run_samples
        for _ in range(min(due, MAX_BURST)):
            if not self._step_and_publish() or self.finished:
                return

    def _anchor(self, now_s: float) -> None:
        """Start a run's schedule now: its sample k (0, 1, ...) is due at now + k periods and
        stamped now + its simulated time (the nominal grid, whenever it is published)."""
        self._origin_s = now_s
        self._origin_ns = self.get_clock().now().nanoseconds - self.sim.sample_period_ns
        self._run_samples = 0

    def behind_s(self, now_s: float | None = None) -> float:
        """How far the published samples lag their schedule (s; 0 when on time)."""
        if self._origin_s is None:
            return 0.0
        now_s = time.monotonic() if now_s is None else now_s
        return max(0.0, now_s - self._origin_s - (self._run_samples - 1) * self._period_s)

    def _step_and_publish(self) -> bool:
        """Step the simulator by one sample and publish what is due; False once stopped."""
        sample = self.sim.step_sample()
        if sample is None:
            self.sim.close()
            if self._settings['end_of_task'] == 'stop':
                self.finished = True
                self._timer.cancel()
                self.get_logger().info(f'task over after {self.samples} samples: stopped')
                return False
            self.run_index += 1
            self.sim = self._new_sim()
            if self.sim.fixture != self._published_fixture:
                self._publish_fixture()
            # the next run's schedule starts once its scene is loaded: the load is a gap
            # between two runs, not samples
            self._anchor(time.monotonic())
            sample = self.sim.step_sample()
        self._run_samples += 1
        s = self._settings
        self.current_cf = sample.contact_formation
        wrench_due, pose_due = self._timing.due(self.samples)
        # stamps on the nominal grid of simulated time: a late sample keeps its own stamp
        true_ns = self._origin_ns + sample.stamp_ns
        if wrench_due:
            self._label_msg.data = sample.contact_formation
            self._label_pub.publish(self._label_msg)
            stamp = _stamp(self._timing.stamp_ns(0, true_ns))
            if sample.wrench_valid:
                self._publish_wrench(self._wrench_pub, self._wrench_msg, stamp, sample.wrench)
            else:
                self.dropped_wrench += 1
                self.get_logger().warning(
                    f'non-finite wrench estimate at sample {self.samples}: dropped '
                    f'({self.dropped_wrench} so far)', throttle_duration_sec=5.0)
            self._publish_wrench(self._true_pub, self._true_msg, stamp, sample.true_wrench)
        if pose_due:
            p, q = sample.position, sample.quaternion_xyzw
            pm = self._pose_msg
            pm.header.stamp = _stamp(self._timing.stamp_ns(1, true_ns))
            pm.header.frame_id = s['pose_frame_id']
            pos, ori = pm.pose.position, pm.pose.orientation
            pos.x, pos.y, pos.z = p.tolist()
            ori.x, ori.y, ori.z, ori.w = q.tolist()
            self._pose_pub.publish(pm)
        self.samples += 1
        return True

    def _publish_wrench(self, pub, msg: WrenchStamped, stamp, wrench) -> None:
        msg.header.stamp, msg.header.frame_id = stamp, self._settings['wrench_frame_id']
        f, t = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = wrench.tolist()
        pub.publish(msg)

    def _report(self) -> None:
        now_s = time.monotonic()
        elapsed = now_s - self._report_s
        rate = (self.samples - self._samples_at_report) / elapsed if elapsed > 0 else 0.0
        self._report_s, self._samples_at_report = now_s, self.samples
        if self._intervals_s:
            jitter = np.abs(np.asarray(self._intervals_s) - self._period_s)
            p50, p99 = (float(v) * 1e3 for v in np.percentile(jitter, [50, 99]))
        else:
            p50 = p99 = float('nan')
        self._intervals_s.clear()
        target = 1.0 / self._period_s
        behind = self.behind_s(now_s)
        # hardware_id: the simulated robot, named by its FRI stream (the recognizer that
        # reads it reports the same id)
        status = DiagnosticStatus(name=diagnostic_name(self, 'simulator'),
                                  hardware_id=stream_id(self._wrench_pub.topic_name,
                                                        self._pose_pub.topic_name))
        if self.finished:
            status.level, status.message = DiagnosticStatus.OK, 'task finished, stopped'
        elif self._waiting_since_s is not None:
            status.level = DiagnosticStatus.OK
            status.message = (f"waiting for {self._settings['wait_for_subscribers']} "
                              f'subscriber(s) on {WRENCH_TOPIC}')
        elif self.dropped_wrench:
            status.level = DiagnosticStatus.WARN
            status.message = (f'publishing at {rate:.1f} Hz; {self.dropped_wrench} non-finite '
                              'wrench estimate(s) dropped')
        elif rate < (1.0 - RATE_TOLERANCE) * target or behind > MAX_BEHIND_S:
            status.level = DiagnosticStatus.WARN
            status.message = (f'publishing at {rate:.1f} Hz, nominal {target:.1f} Hz: the '
                              f'simulation runs {behind:.3f} s behind its schedule (stamps '
                              'stay on the simulated time grid)')
        else:
            status.level, status.message = DiagnosticStatus.OK, f'publishing at {rate:.1f} Hz'
        values = {
            'rate_hz': f'{rate:.2f}', 'target_rate_hz': f'{target:.2f}',
            'behind_s': f'{behind:.4f}',
            'jitter_p50_ms': f'{p50:.3f}', 'jitter_p99_ms': f'{p99:.3f}',
            'samples': str(self.samples), 'contact_formation': self.current_cf,
            'fri_model': self.sim.fri_model, 'motion': self.sim.task.motion,
            'wrench_dropped': str(self.dropped_wrench),
            'task': str(self._settings['task']), 'run': str(self.run_index),
            'seed': str(self._settings['seed'] + self.run_index),
            'sim_time_s': f'{self.sim.time_s:.2f}',
            'device': 'simulated KUKA LWR (PyBullet)',
        }
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    def destroy_node(self) -> None:
        self.sim.close()
        super().destroy_node()


def _stamp(stamp_ns: int) -> Time:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run cf_recognition lwr_sim``; returns the exit status."""
    return run_node(lambda: LwrSimNode(argv=sys.argv if args is None else args), NODE_NAME,
                    args)

if __name__ == '__main__':
    sys.exit(main())
