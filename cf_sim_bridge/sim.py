"""The simulator core: one run of a task, stepped one FRI sample (10 ms) at a time.

    sim = LwrCornerSim('A', seed=7)
    while (sample := sim.step_sample()) is not None:
        sample.stamp_ns, sample.wrench, sample.position, sample.quaternion_xyzw,
        sample.contact_formation

Inside a sample period: physics at 1 kHz, the impedance controller at 500 Hz (each torque held
for two physics steps, re-sent before each because PyBullet clears TORQUE_CONTROL torques after
a step), the contact wrench read and low-pass filtered at the control rate, and at the end of
the period the FRI-like measurement and the ground-truth label. The seed draws the run (task
variation, friction, corner position), the operator's hand and the measurement noise. Same
seed, same run.

The operator's hand (``guidance.OperatorGuidance``; the paper's demonstrations are hand-guided):
at every control step its force and torque on the cube are computed from the set-point's
velocity (the difference of consecutive set-points) and the run's random hand terms, applied at
the cube centre with ``applyExternalForce``/``applyExternalTorque`` in the world frame before
each physics step (PyBullet clears external forces after every ``stepSimulation``, so they are
re-applied each step), and added to the contact wrench the FRI model estimates: the reported
wrench is the net external wrench on the cube, contact plus hand, in the tool frame. A task's
``variation: {guidance_force_n: 0}`` turns the hand off.

The stand can be moved (a task's ``fixture:`` placement and the ``fixture_offset_m`` /
``fixture_yaw_deg`` variation, drawn from its own stream of the seed): the plan, the operator's
hand and the wander are computed in the stand's frame as for an unmoved stand, and mapped to
the world at the PyBullet boundary (set-points to the controller, the hand's wrench to the
world, the cube pose back into the stand's frame for the hand). ``fixture`` is the stand's pose
as a lab would know it (the nominal corner moved and turned; the per-run corner jitter of a
bolted stand stays unknown), published as ``sim/fixture_pose``.

This module imports no rclpy; ``sim_node`` is its real-time shell, ``record`` its headless one.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from cf_recognition.core.features import quaternion_product
from cf_recognition.core.fixture import FixturePose
from cf_sim_bridge.controller import ImpedanceController, ImpedanceGains
from cf_sim_bridge.fri import FriEstimator, FriNoiseModel
from cf_sim_bridge.fri_torque import FRI_MODELS, TorqueFriEstimator, TorqueFriModel, urdf_chain
from cf_sim_bridge.guidance import OperatorGuidance
from cf_sim_bridge.labeller import VERTEX_TOLERANCE_M, cube_vertex_counts, label_from_counts
from cf_sim_bridge.scene import (
    PLANE_NORMALS,
    CornerScene,
    SceneConfig,
    matrix_from_quaternion,
    yaw_matrix,
)
from cf_sim_bridge.tasks import MOTIONS, Plan, Task, load_task, realise_task

#: entropy mixed with the seed for the operator's hand, so that adding it left the run's other
#: draws (plan, noise) as they were
GUIDANCE_STREAM = 0x68616E64
#: entropy mixed with the seed for the stand's placement (the same reason)
FIXTURE_STREAM = 0x66697874
#: a first guess of the arm's joints (rad) near the corner, from which IK starts
Q_GUESS = (0.43, 1.1, 0.0, -1.35, -0.75, -0.4, -1.05)
SAMPLE_PERIOD_NS = 10_000_000


@dataclass(frozen=True)
class FriSample:
    """One FRI-like sample: estimated external wrench at the tool (fx, fy, fz in N, tx, ty, tz
    in N m, tool frame), measured tool pose in the base frame (position (3,) m, quaternion (4,)
    x, y, z, w), the same stamp for both, and the ground-truth contact formation."""

    stamp_ns: int
    wrench: np.ndarray
    position: np.ndarray
    quaternion_xyzw: np.ndarray
    contact_formation: str
    #: the true net external wrench (contact + hand) at the TCP in the true tool frame (6,),
    #: at the end of the sample period: the ground truth of ``wrench``
    true_wrench: np.ndarray | None = None
    #: False when the estimate is not finite: ``wrench`` must then not be reported
    wrench_valid: bool = True


@dataclass
class SimStats:
    """What a run did, for reports and checks."""

    samples: int = 0
    arm_contact_samples: int = 0          # samples in which an arm link touched a slab
    max_true_force_n: float = 0.0
    dropped_wrench_samples: int = 0       # samples whose wrench estimate was not finite
    label_counts: dict[str, int] = field(default_factory=dict)


class LwrCornerSim:
    """One run of ``task`` ('A', 'B', 'short', a path or a Task) drawn from ``seed``.

    ``step_sample()`` advances one sample period (10 ms at the default ``sample_hz``) and returns
    a FriSample, or None once the task is over. Physics runs at ``scene_config.physics_hz``
    (1 kHz), the controller at ``control_hz`` (500 Hz; must divide the physics rate) and the
    samples at ``sample_hz`` (must divide the control rate).
    Attributes: ``task``, ``plan`` (the realised set-points), ``duration_s``, ``n_samples``
    (how many samples the run has), ``stats`` (SimStats), ``time_s`` (simulated time).
    """

    def __init__(self, task: str | Task, seed: int = 0, *, start_stamp_ns: int = 0,
                 scene_config: SceneConfig | None = None, gains: ImpedanceGains | None = None,
                 fri_model: str | None = None, fri: TorqueFriModel | FriNoiseModel | None = None,
                 control_hz: float = 500.0, sample_hz: float = 100.0, settle_s: float = 0.3,
                 motion: str | None = None):
        self.task = load_task(task)
        if motion is not None and motion != self.task.motion:
            if motion not in MOTIONS:
                raise ValueError(f'motion {motion!r} is not one of {", ".join(MOTIONS)}')
            self.task = dataclasses.replace(self.task, motion=motion)
        self.seed = int(seed)
        base = scene_config or SceneConfig()
        self.gains = gains or ImpedanceGains()
        rng = np.random.default_rng(self.seed)
        plan_rng, noise_rng = (np.random.default_rng(s) for s in rng.integers(0, 2**63, 2))
        self.plan: Plan = realise_task(self.task, plan_rng, base.corner_m, base.cube_side_m,
                                       self.gains.translational_stiffness)
        variation = self.task.variation_settings()
        fixture_rng = np.random.default_rng([self.seed, FIXTURE_STREAM])
        offset = np.asarray(self.task.fixture_offset_m) + fixture_rng.uniform(-1.0, 1.0, 3) * \
            np.asarray(variation['fixture_offset_m'], dtype=float)
        yaw = self.task.fixture_yaw_deg + fixture_rng.uniform(-1.0, 1.0) * \
            float(variation['fixture_yaw_deg'])
        #: the stand's pose in the base frame, as the lab knows it (see the module docstring)
        self.fixture = FixturePose.from_offset_yaw(base.corner_m, offset, yaw)
        self._moved = bool(np.any(offset != 0.0) or yaw != 0.0)
        # plan frame (the unmoved stand) -> world: p_w = c_f + R_f (p - c_nominal)
        self._nominal = np.asarray(base.corner_m, dtype=float)
        self._fixture_origin = np.asarray(self.fixture.position_m)
        self._turn = yaw_matrix(yaw)
        self._turn_q = self.fixture.quaternion_xyzw
        corner_world = tuple(self._to_world_point(self.plan.corner_m).tolist()) \
            if self._moved else self.plan.corner_m
        self.config = SceneConfig(**{**base.__dict__, 'corner_m': corner_world,
                                     'corner_yaw_deg': float(yaw),
                                     'lateral_friction': self.plan.lateral_friction})
        physics_steps = self.config.physics_hz / control_hz
        if abs(physics_steps - round(physics_steps)) > 1e-9 or physics_steps < 1:
            raise ValueError('control_hz must divide physics_hz')
        self._physics_per_control = int(round(physics_steps))
        self._control_dt_s = 1.0 / control_hz
        controls = control_hz / sample_hz
        if abs(controls - round(controls)) > 1e-9 or controls < 1:
            raise ValueError(f'sample_hz={sample_hz} must divide control_hz={control_hz}')
        self._controls_per_sample = int(round(controls))
        self.sample_period_ns = int(round(1e9 / sample_hz))
        self.duration_s = self.plan.duration_s
        self.n_samples = int(math.floor(self.duration_s * sample_hz + 1e-9))
        self.scene = CornerScene(self.config)
        self._planes_points = np.tile(np.asarray(self.config.corner_m), (3, 1))
        self._plane_normals = self.scene.plane_normals if self._moved else PLANE_NORMALS
        self._planes_rows = self._planes_points.tolist()
        self._normal_rows = np.asarray(self._plane_normals, dtype=float).tolist()
        q0 = self._initial_joints()
        self.controller = ImpedanceController(self.scene, self.gains, q0)
        self.fri_model, fri = self._fri_parameters(fri_model, fri)
        if self.fri_model == 'torque':
            self.fri = TorqueFriEstimator(fri, noise_rng, urdf_chain(self.scene.urdf_text),
                                          self.config.cube_mass_kg, self._controls_per_sample)
        else:
            self.fri = FriEstimator(fri, noise_rng)
        self._true_wrench_tool = np.zeros(6)
        self._contact_wrench = np.zeros(6)
        self._wrench_world = np.zeros(6)
        self.stats = SimStats()
        n_settle = int(round(settle_s / self._control_dt_s))
        self.guidance = OperatorGuidance(
            self.task.variation_settings(),
            np.random.default_rng([self.seed, GUIDANCE_STREAM]), self._control_dt_s, n_settle,
            self.n_samples * self._controls_per_sample, self.plan.corner_m,
            self.config.cube_side_m)
        self._step = 0                              # control steps so far, settling included
        self._last_setpoint = None
        self._hand_force_n = [0.0, 0.0, 0.0]
        self._hand_torque_nm = [0.0, 0.0, 0.0]
        self._start_stamp_ns = int(start_stamp_ns)
        self._k = 0
        self.time_s = 0.0
        self._in_contact = [False, False, False]
        self._arm_contact = False
        self._true_force_n = 0.0
        self._read_pose()
        first = self.plan.segments[0]
        for _ in range(n_settle):
            self._control_step(first.position_m, first.quaternion_xyzw, first.force_n,
                               filter_wrench=False)

    def _to_world_point(self, p) -> np.ndarray:
        return self._fixture_origin + self._turn @ (np.asarray(p, dtype=float) - self._nominal)

    def _to_world(self, position, quaternion) -> tuple[list, tuple]:
        """A set-point of the plan (the stand's frame) in the world."""
        return (self._to_world_point(position).tolist(),
                quaternion_product(self._turn_q, quaternion))

    def _fri_parameters(self, fri_model, fri):
        """The FRI model's name and parameters: the arguments, else the task's, else the
        model's defaults (a task's parameters apply only to the model it names)."""
        name = fri_model or self.task.fri_model
        if name not in FRI_MODELS:
            raise ValueError(f'fri_model {name!r} is not one of {", ".join(FRI_MODELS)}')
        if fri is None and name == self.task.fri_model:
            fri = self.task.fri
        if fri is None:
            fri = TorqueFriModel() if name == 'torque' else FriNoiseModel()
        expected = TorqueFriModel if name == 'torque' else FriNoiseModel
        if not isinstance(fri, expected):
            raise ValueError(f'fri_model {name!r} takes {expected.__name__} parameters')
        return name, fri

    def _initial_joints(self) -> list[float]:
        """Joints that put the cube at the first set-point (IK, iterated from Q_GUESS)."""
        sc = self.scene
        first = self.plan.segments[0]
        target_p, target_q = first.position_m, first.quaternion_xyzw
        if self._moved:
            target_p, target_q = self._to_world(target_p, target_q)
        q = list(Q_GUESS)
        for _ in range(30):
            sc.reset_joints(q)
            q = list(pb.calculateInverseKinematics(
                sc.robot, sc.cube_link, target_p, target_q,
                restPoses=list(Q_GUESS), maxNumIterations=100, residualThreshold=1e-6,
                physicsClientId=sc.client))
        sc.reset_joints(q)
        return q

    def _read_pose(self) -> None:
        # the cube pose and joint state after the last physics step: used by the contact
        # wrench, the FRI model, the labeller and the controller's next torques (nothing moves
        # in between); the rotation matrix is made when asked for (``_rotation``)
        self._position, self._quaternion, self._q, self._qd = self.scene.state()
        self._rotation_cache = None

    @property
    def _rotation(self) -> np.ndarray:
        """The cube's rotation matrix (3, 3) now, from its quaternion (made once per step)."""
        r = self._rotation_cache
        if r is None:
            r = self._rotation_cache = matrix_from_quaternion(self._quaternion)
        return r

    @property
    def _rotation_rows(self) -> list[list[float]]:
        return self._rotation.tolist()

    def _control_step(self, position_d, quaternion_d, force_set_n=(0.0, 0.0, 0.0),
                      filter_wrench: bool = True) -> None:
        sc = self.scene
        c, robot, joints = sc.client, sc.robot, sc.joints
        if self._moved:
            world_p, world_q = self._to_world(position_d, quaternion_d)
        else:
            world_p, world_q = position_d, quaternion_d
        ctl = self.controller
        tau = ctl.torques(world_p, world_q, self._position, self._quaternion,
                          self._rotation if ctl.refresh_due else None, self._q, self._qd)
        guide = self.guidance
        if guide.enabled:
            velocity, angular_velocity = self._setpoint_rates(position_d, quaternion_d)
            if self._moved:
                # the hand works in the stand's frame: the cube pose into it, its wrench out
                turn = self._turn
                position_s = self._nominal + turn.T @ (np.asarray(self._position)
                                                       - self._fixture_origin)
                rows_s = (turn.T @ self._rotation).tolist()
                force, torque = guide.wrench(
                    self._step, velocity, angular_velocity, force_set_n, self._in_contact,
                    guide.gaps_m(position_s, rows_s))
                force, torque = (turn @ force).tolist(), (turn @ torque).tolist()
            else:
                force, torque = guide.wrench(
                    self._step, velocity, angular_velocity, force_set_n, self._in_contact,
                    guide.gaps_m(self._position, self._rotation_rows))
            self._hand_force_n, self._hand_torque_nm = force, torque
            centre = list(self._position)
        self._step += 1
        for _ in range(self._physics_per_control):
            pb.setJointMotorControlArray(robot, joints, pb.TORQUE_CONTROL, forces=tau,
                                         physicsClientId=c)
            if guide.enabled:
                pb.applyExternalForce(robot, sc.cube_link, force, centre, pb.WORLD_FRAME,
                                      physicsClientId=c)
                pb.applyExternalTorque(robot, sc.cube_link, torque, pb.WORLD_FRAME,
                                       physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)
        self._read_pose()
        wrench_world, self._in_contact, arm = sc.contact_wrench(self._position)
        self._arm_contact = self._arm_contact or arm
        if filter_wrench:
            # this step's contact wrench; its force's magnitude and the tool-frame net wrench
            # are made once per sample, from the last step's (``step_sample``)
            self._contact_wrench = wrench_world
            if guide.enabled:
                # the FRI estimates the net external wrench: contact plus the operator's hand
                wrench_world = wrench_world + np.array(force + torque)
            self._wrench_world = wrench_world
            if self.fri_model == 'torque':
                self.fri.update(wrench_world, ctl.last_jacobian, ctl.last_qdot, None,
                                self._control_dt_s)
            else:
                # force and torque into the tool frame at once: [R^T f, R^T t]
                self.fri.update(wrench_world.reshape(2, 3).dot(self._rotation).ravel(),
                                self._control_dt_s)

    def _setpoint_rates(self, position_d, quaternion_d) -> tuple[tuple, tuple]:
        """The set-point's velocity (3,) m/s and angular velocity (3,) rad/s (world frame), from
        the difference with the previous control step's set-point (zero at the first)."""
        last, self._last_setpoint = self._last_setpoint, (position_d, quaternion_d)
        if last is None:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        inv_dt = 1.0 / self._control_dt_s
        p0, q0 = last
        velocity = ((position_d[0] - p0[0]) * inv_dt, (position_d[1] - p0[1]) * inv_dt,
                    (position_d[2] - p0[2]) * inv_dt)
        # q_d * q0^-1 (world frame), small angle: w = 2 vec / dt, sign of the shorter turn
        ex, ey, ez, ew = quaternion_product(quaternion_d, (-q0[0], -q0[1], -q0[2], q0[3]))
        f = (2.0 if ew >= 0.0 else -2.0) * inv_dt
        return velocity, (f * ex, f * ey, f * ez)

    def step_sample(self) -> FriSample | None:
        """Advance one sample period (10 ms); the sample at its end, or None after the task."""
        if self._k >= self.n_samples:
            return None
        self._arm_contact = False
        dt = self._control_dt_s
        setpoint = self.plan.setpoint
        for _ in range(self._controls_per_sample):
            pos_d, quat_d, seg = setpoint(self.time_s)
            self._control_step(pos_d, quat_d, seg.force_n)
            self.time_s += dt
        self._k += 1
        f = self._contact_wrench[:3]
        self._true_force_n = math.sqrt(float(f @ f))
        rot = self._rotation
        wrench_world = self._wrench_world
        # force and torque into the tool frame at once: [R^T f, R^T t] (a new array)
        self._true_wrench_tool = wrench_world.reshape(2, 3).dot(rot).ravel()
        label = label_from_counts(cube_vertex_counts(
            self._position, rot, self.config.cube_side_m, self._planes_rows, self._normal_rows,
            self._in_contact, VERTEX_TOLERANCE_M))
        dt_s = self.sample_period_ns * 1e-9
        if self.fri_model == 'torque':
            wrench, position_meas, quaternion_meas, valid = self.fri.measure(
                self._q, dt_s, rot)
        else:
            wrench, position_meas, quaternion_meas = self.fri.measure(
                self._position, self._quaternion, rot, dt_s)
            valid = bool(np.isfinite(wrench).all())
        st = self.stats
        st.dropped_wrench_samples += int(not valid)
        st.samples += 1
        st.arm_contact_samples += int(self._arm_contact)
        st.max_true_force_n = max(st.max_true_force_n, self._true_force_n)
        st.label_counts[label] = st.label_counts.get(label, 0) + 1
        return FriSample(self._start_stamp_ns + self._k * self.sample_period_ns, wrench,
                         position_meas, quaternion_meas, label, self._true_wrench_tool, valid)

    @property
    def true_force_n(self) -> float:
        """Magnitude of the true contact force at the last control step (N)."""
        return self._true_force_n

    @property
    def hand_wrench(self) -> np.ndarray:
        """The operator's force (N) and torque (N m) on the cube at the last control step, world
        frame (6,): zero when the guidance is off."""
        return np.array(self._hand_force_n + self._hand_torque_nm)

    def expected_cf(self) -> str | None:
        """The CF the task expects now (None while moving), for checks."""
        seg = self.plan.setpoint(max(self.time_s - 1e-9, 0.0))[2]
        return seg.cf if self.time_s >= seg.t_reach_s else None

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> LwrCornerSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
