"""The FRI as the robot computes it: the wrench from seven joint torques, the pose from encoders.

A KUKA LWR / LBR iiwa has no force sensor at its flange. Its controller estimates the external
wrench at the TCP from the torque sensors in its seven joints, through its dynamic model and the
Jacobian, and reports the TCP pose from its measured joint angles through its kinematic model.
``fri_model: torque`` (the default) simulates that chain; ``fri_model: ideal`` keeps the older
model of ``cf_sim_bridge.fri`` (true wrench + low-pass + bias + noise, true pose + noise).

Wrench, at every control step (500 Hz, where the contact data is read):

    tau_ext = J^T w_ext                          true external joint torques (7,)
    tau_hat = tau_ext + o(t) + tau_f(qdot) + J^T w_load + n
    F_hat   = (J^T)^+_lambda tau_hat             damped pseudo-inverse, world frame, at the TCP

- ``w_ext`` (6,): the net external wrench on the cube at its centre (contact forces from
  PyBullet's contact points plus the operator's hand, ``guidance``), world frame; ``J`` (6, 7)
  the Jacobian of the cube centre that the impedance controller computed for the same step.
- ``o(t)``: per-joint torque-sensor offsets, each an Ornstein-Uhlenbeck process (stationary
  standard deviation ``torque_offset_nm``, correlation time ``offset_time_constant_s``),
  drawn fresh for each run (temperature drift of strain-gauge sensors).
- ``tau_f``: residual joint friction that the robot's model does not cancel, with the sign of
  the joint velocity: ``coulomb_friction_nm * tanh(qdot / friction_velocity_rad_s) +
  viscous_friction_nm_s_per_rad * qdot`` (the tanh stands for the stiction band around
  qdot = 0, where the sign of a Coulomb term is undefined).
- ``w_load``: the misidentified load (tool + cube): the model's mass is off by
  ``load_mass_error_kg`` and its centre of mass by ``load_com_error_m`` (tool frame), so the
  gravity compensation leaves the difference of the two gravity wrenches in the estimate; it
  turns with the tool.
- ``n``: white sensor noise, ``torque_noise_nm`` per joint and control step.
- The pseudo-inverse is damped only near a singularity (Nakamura / Maciejewski): with sigma_min
  the smallest singular value of J, lambda^2 = ``damping_max``^2 (1 - (sigma_min /
  ``singular_threshold``)^2) when sigma_min < ``singular_threshold``, else 0. Away from a
  singularity it is the exact least-squares inverse; near one the torque errors are amplified
  by up to 1 / (2 ``damping_max``). It is refreshed once per FRI sample (10 ms).
- The estimate is low-pass filtered as the controller does (first order,
  ``lowpass_time_constant_s``, at the control rate) and sampled at the FRI rate. The filter acts
  on tau_hat and the (per sample constant) pseudo-inverse is applied at the sample: both are
  linear, so this equals filtering F_hat, for one 6x7 product per sample instead of per step.
  The per-step torques of a sample period are evaluated together at its end (nothing reads
  them in between), and the filter over the period in closed form:
  f_k = (1 - a)^k f_0 + sum_j a (1 - a)^(k-1-j) tau_j, a = dt / (T + dt).
- The reported wrench is F_hat turned into the *measured* tool frame (the controller only knows
  its own pose). A non-finite estimate (``valid`` False) is never reported: the caller drops it.

Pose, at every FRI sample: the measured joint angles are the true ones plus encoder noise
(``encoder_noise_rad``), quantised to ``encoder_resolution_rad``; the controller's forward
kinematics has a small calibration error: every joint origin of the URDF chain moved by
``link_position_error_m`` and turned by ``link_orientation_error_rad`` per axis, and every joint
zero off by ``joint_offset_error_rad`` (all Gaussian standard deviations). The calibration error
belongs to the robot, not to a run: it is drawn from ``robot_seed`` (every seed of a study then
runs on the same robot, as the paper's demonstrations did); offsets and noise come from the run's
generator. Simplification: the estimate's Jacobian is the exact one (PyBullet's); the
calibration error enters the pose only.

Where the default values come from, each with its source or stated as an assumption:
docs/simulator.md, "FRI parameters and their sources".

This module imports no rclpy; PyBullet only for the URDF path.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from cf_sim_bridge import small_linalg

#: maximum joint torques of the LBR iiwa 7 R800 (N m), axes 1-7 (data sheet)
IIWA7_MAX_TORQUE_NM = (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0)
GRAVITY_M_S2 = 9.81


def _per_joint(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class TorqueFriModel:
    """Parameters of the joint-torque FRI model (see the module docstring for each reason)."""

    lowpass_time_constant_s: float = 0.015
    torque_noise_nm: float = 0.05
    torque_offset_nm: tuple[float, ...] = _per_joint(0.0025 * t for t in IIWA7_MAX_TORQUE_NM)
    offset_time_constant_s: float = 60.0
    coulomb_friction_nm: tuple[float, ...] = (0.1, 0.1, 0.05, 0.05, 0.03, 0.02, 0.02)
    viscous_friction_nm_s_per_rad: tuple[float, ...] = (0.05, 0.05, 0.03, 0.03, 0.02, 0.01, 0.01)
    friction_velocity_rad_s: float = 0.01
    load_mass_error_kg: float = 0.03
    load_com_error_m: tuple[float, float, float] = (0.003, -0.002, 0.004)
    damping_max: float = 0.05
    singular_threshold: float = 0.04
    encoder_resolution_rad: float = math.radians(0.01)
    encoder_noise_rad: float = math.radians(0.002)
    joint_offset_error_rad: float = math.radians(0.01)
    link_position_error_m: float = 1.0e-4
    link_orientation_error_rad: float = 1.0e-4
    robot_seed: int = 0


#: keys that must be > 0 (the rest of the non-negative ones may be 0: that error switched off)
_POSITIVE = {'offset_time_constant_s', 'friction_velocity_rad_s', 'damping_max',
             'singular_threshold'}
#: keys that may be negative (signed errors), each with the largest magnitude that makes sense
_SIGNED_LIMITS = {'load_mass_error_kg': 10.0, 'load_com_error_m': 1.0}


def torque_model_from_mapping(values: dict, where: str) -> TorqueFriModel:
    """A TorqueFriModel from a task file's ``fri`` mapping; ValueError naming the bad key.

    Noise, offsets, friction, resolutions and calibration errors must be finite and >= 0
    (time constants, the friction band and the damping > 0: with no damping a singular
    configuration makes the estimate non-finite); the load errors are signed but finite and
    bounded (|mass| <= 10 kg, |centre of mass| <= 1 m per axis), per-joint lists have 7 values.
    """
    known = {f.name: f for f in fields(TorqueFriModel) }
    unknown = set(values) - set(known)
    if unknown:
        raise ValueError(f'{where}: unknown fri key(s) {sorted(unknown)} for fri_model torque; '
                         f'known: {sorted(known)}')
    default = TorqueFriModel()
    out = {}
    for key, value in values.items():
        ref = getattr(default, key)
        if key == 'robot_seed':
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f'{where}: fri robot_seed must be a whole number >= 0, '
                                 f'got {value!r}')
            out[key] = value
            continue
        if isinstance(ref, tuple):
            if not isinstance(value, list) or len(value) != len(ref):
                raise ValueError(f'{where}: fri {key} must be a list of {len(ref)} numbers '
                                 f'(default {list(ref)}), got {value!r}')
            items = value
        else:
            items = [value]
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f'{where}: fri {key} must be finite numbers, got {value!r}')
            if key in _SIGNED_LIMITS:
                if abs(v) > _SIGNED_LIMITS[key]:
                    raise ValueError(f'{where}: fri {key}={value!r} is beyond +-'
                                     f'{_SIGNED_LIMITS[key]:g}: no load model is that wrong')
            elif v < 0 or (key in _POSITIVE and v == 0):
                bound = '> 0' if key in _POSITIVE else '>= 0'
                raise ValueError(f'{where}: fri {key} must be {bound}, got {value!r}')
        out[key] = tuple(float(v) for v in items) if isinstance(ref, tuple) else float(value)
    return TorqueFriModel(**out)


#: the FRI models a task can choose (``fri_model``); the first is the default
FRI_MODELS = ('torque', 'ideal')


def parse_fri(fri_model, values, where: str):
    """The FRI model of a task file: ``fri_model`` ('torque' or 'ideal') and its ``fri``
    mapping of parameter overrides -> TorqueFriModel or fri.FriNoiseModel; ValueError naming
    the bad key."""
    from cf_sim_bridge.fri import FriNoiseModel
    if fri_model not in FRI_MODELS:
        raise ValueError(f'{where}: fri_model {fri_model!r} is not one of {", ".join(FRI_MODELS)}')
    values = {} if values is None else values
    if not isinstance(values, dict):
        raise ValueError(f'{where}: fri must be a mapping of FRI model parameters')
    if fri_model == 'torque':
        return torque_model_from_mapping(values, where)
    known = {f.name for f in fields(FriNoiseModel)}
    if set(values) - known:
        raise ValueError(f'{where}: unknown fri key(s) {sorted(set(values) - known)} for '
                         f'fri_model ideal; known: {sorted(known)}')
    for key, value in values.items():
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or value < 0
                or (key.endswith('time_constant_s') and value == 0)):
            raise ValueError(f'{where}: fri {key} must be a finite number >= 0 (time constants '
                             f'> 0), got {value!r}')
    return FriNoiseModel(**{k: float(v) for k, v in values.items()})


# -- forward kinematics of the URDF chain, with a calibration error ------------------------------

def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _small_rotation(v) -> np.ndarray:
    """Rotation matrix of the rotation vector v (3,) (Rodrigues)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-15:
        return np.eye(3)
    k = np.asarray(v, dtype=float) / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


_JOINT = re.compile(r'<joint name="[^"]*" type="(revolute|fixed)">(.*?)</joint>', re.S)
_ATTR = re.compile(r'(rpy|xyz)="([^"]*)"')


def urdf_chain(urdf_text: str) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """The serial chain of a URDF written by ``scene.merged_robot_urdf`` (joints in file
    order, each the child of the one before): per joint (T_parent_joint (4, 4) from its
    origin, axis (3,) or None for a fixed joint)."""
    chain = []
    for kind, body in _JOINT.findall(urdf_text):
        origin = re.search(r'<origin([^>]*)/>', body)
        attrs = dict(_ATTR.findall(origin.group(1))) if origin else {}
        t = np.eye(4)
        t[:3, :3] = _rpy_matrix(*(float(v) for v in attrs.get('rpy', '0 0 0').split()))
        t[:3, 3] = [float(v) for v in attrs.get('xyz', '0 0 0').split()]
        axis = re.search(r'<axis xyz="([^"]*)"', body)
        chain.append((t, np.array([float(v) for v in axis.group(1).split()])
                      if kind == 'revolute' else None))
    return chain


class Kinematics:
    """Forward kinematics of the tool (cube centre) from joint angles, through the URDF chain
    with an optional calibration error drawn from ``rng``: origin shifts (m) and turns (rad)
    per axis and joint zero offsets (rad), each Gaussian with the given standard deviation.
    Every axis of the arm is the joint frame's z (as in the iiwa URDF)."""

    def __init__(self, chain, rng: np.random.Generator | None = None,
                 position_error_m: float = 0.0, orientation_error_rad: float = 0.0,
                 joint_offset_rad: float = 0.0):
        # fold the fixed joints into their neighbours: per revolute joint A_i = (fixed
        # transforms since the last revolute joint) T_origin_i, then a tail after the last one;
        # the tool is A_1 Rz(q_1) A_2 Rz(q_2) ... A_n Rz(q_n) tail
        segments, pending = [], np.eye(4)
        for t, axis in chain:
            if axis is not None and not np.allclose(axis, (0.0, 0.0, 1.0)):
                raise ValueError('Kinematics: every joint axis must be z')
            t = t.copy()
            if rng is not None:
                t[:3, 3] += position_error_m * rng.standard_normal(3)
                t[:3, :3] = t[:3, :3] @ _small_rotation(orientation_error_rad
                                                        * rng.standard_normal(3))
            pending = pending @ t
            if axis is not None:
                segments.append(pending)
                pending = np.eye(4)
        self._segments = np.array(segments).reshape(-1, 4, 4)          # (n, 4, 4)
        self._columns_0 = self._segments[:, :, 0].copy()
        self._columns_1 = self._segments[:, :, 1].copy()
        self._turned = self._segments.copy()           # columns 0 and 1 rewritten per call
        self._tail = pending
        n_revolute = len(segments)
        self.joint_offset_rad = (joint_offset_rad * rng.standard_normal(n_revolute)
                                 if rng is not None else np.zeros(n_revolute))

    def tool_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation (3, 3) of the last link of the chain for angles q (n,)."""
        q = np.asarray(q, dtype=float) + self.joint_offset_rad
        c, s = np.cos(q)[:, None], np.sin(q)[:, None]
        a0, a1, m = self._columns_0, self._columns_1, self._turned
        # A_i Rz(q_i) for every joint at once: the first two columns turn, the others are A_i's
        m[:, :, 0] = c * a0 + s * a1
        m[:, :, 1] = c * a1 - s * a0
        t = m[0]
        for k in range(1, m.shape[0]):
            t = t.dot(m[k])
        t = t.dot(self._tail)
        return t[:3, 3].copy(), t[:3, :3].copy()


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3)."""
    from cf_sim_bridge.scene import quaternion_from_matrix
    q = np.array(quaternion_from_matrix(r))
    q /= math.sqrt(float(q @ q))
    return -q if q[3] < 0 else q


# -- the estimator -------------------------------------------------------------------------------

class TorqueFriEstimator:
    """Joint-torque FRI estimate and encoder pose for one run (see the module docstring).

    ``update(wrench_world, jacobian, qdot, rotation, dt_s)`` at every control step: the true
    external wrench (6,) at the cube centre in the world frame, the Jacobian (6, 7) there, the
    joint velocities (7,), the cube's true rotation (3, 3). ``measure(q, dt_s)`` at each FRI
    sample, given the true joint angles (7,): returns (wrench (6,) in the measured tool frame,
    position (3,), quaternion (4,) x y z w, valid: False when the estimate is not finite).
    ``jacobian`` of the last update is used for the sample's pseudo-inverse.
    """

    def __init__(self, model: TorqueFriModel, rng: np.random.Generator, chain,
                 load_mass_kg: float, controls_per_sample: int):
        self.model = m = model
        self.rng = rng
        robot_rng = np.random.default_rng([int(m.robot_seed), 0x6B696E])
        self.kinematics = Kinematics(chain, robot_rng, m.link_position_error_m,
                                     m.link_orientation_error_rad, m.joint_offset_error_rad)
        self._offset_std = np.asarray(m.torque_offset_nm, dtype=float)
        self._offset = rng.standard_normal(7) * self._offset_std
        self._coulomb = np.asarray(m.coulomb_friction_nm, dtype=float)
        self._viscous = np.asarray(m.viscous_friction_nm_s_per_rad, dtype=float)
        self._inv_band = 1.0 / m.friction_velocity_rad_s
        self._filtered = np.zeros(7)
        self._controls = int(controls_per_sample)
        self._noise = np.zeros((self._controls, 7))
        self._noise_k = self._controls
        g = np.array([0.0, 0.0, -GRAVITY_M_S2])
        # gravity wrench error at the TCP (actual load at the centre minus the model's):
        # force -dm g (world), torque -(R c_err) x ((m + dm) g)
        self._load_force = -m.load_mass_error_kg * g
        self._load_weight = (load_mass_kg + m.load_mass_error_kg) * g
        self._load_com = np.asarray(m.load_com_error_m, dtype=float)
        self._jacobian = np.zeros((6, 7))
        self._rotation = np.eye(3)
        # the control steps of the current sample period, not yet filtered (``_flush``)
        self._wrenches: list[np.ndarray] = []
        self._jacobians: list[np.ndarray] = []
        self._qdots: list[np.ndarray] = []
        self._dt_s = 0.0
        self._weights: dict[tuple[int, float], tuple[float, np.ndarray]] = {}
        self._offset_terms: dict[float, tuple[float, np.ndarray]] = {}
        gx, gy, gz = self._load_weight.tolist()
        self._load_weight_xyz = (gx, gy, gz)
        self._load_force_xyz = tuple(self._load_force.tolist())
        self.last_damping = 0.0

    def update(self, wrench_world: np.ndarray, jacobian: np.ndarray, qdot, rotation,
               dt_s: float) -> None:
        """Record one control step (the arrays are kept, not copied: pass fresh ones); the
        arithmetic is done for the whole sample period at once in ``measure`` (the filtered
        torques are only read there). ``rotation`` (3, 3) may be None when ``measure`` is
        given the rotation."""
        if len(self._wrenches) >= self._controls or (self._wrenches and dt_s != self._dt_s):
            self._flush()
        self._wrenches.append(wrench_world)
        self._jacobians.append(jacobian)
        self._qdots.append(qdot)
        self._dt_s = dt_s
        self._jacobian = jacobian
        if rotation is not None:
            self._rotation = rotation

    def _filter_weights(self, k: int, dt_s: float) -> tuple[float, np.ndarray]:
        """The first-order low-pass over k steps in closed form: f_k = d f_0 + w @ tau (k,)."""
        key = (k, dt_s)
        if key not in self._weights:
            alpha = dt_s / (self.model.lowpass_time_constant_s + dt_s)
            self._weights[key] = ((1.0 - alpha) ** k,
                                  alpha * (1.0 - alpha) ** np.arange(k - 1, -1, -1))
        return self._weights[key]

    def _flush(self) -> None:
        """The pending control steps' torque estimates through the low-pass filter."""
        k = len(self._wrenches)
        if k == 0:
            return
        m = self.model
        # the terms that change within a sample: contact + hand, friction, noise. The offsets
        # and the load error change slowly (per sample): added at the sample, after the filter
        # (a first-order low-pass passes a constant unchanged). The noise of a sample period is
        # drawn at its first step.
        if self._noise_k >= self._controls:
            self._noise = m.torque_noise_nm * self.rng.standard_normal((self._controls, 7))
            self._noise_k = 0
        qd = np.array(self._qdots)
        tau = np.einsum('kji,kj->ki', np.array(self._jacobians), np.array(self._wrenches))
        tau += self._coulomb * np.tanh(qd * self._inv_band) + self._viscous * qd
        tau += self._noise[self._noise_k:self._noise_k + k]
        self._noise_k += k
        decay, weights = self._filter_weights(k, self._dt_s)
        self._filtered = decay * self._filtered + weights.dot(tau)
        self._wrenches.clear()
        self._jacobians.clear()
        self._qdots.clear()

    def load_wrench(self, rotation: np.ndarray) -> np.ndarray:
        """The misidentified load's gravity wrench at the TCP (6,), world frame, for the tool's
        true rotation (3, 3): actual minus modelled, force -dm g, torque -(R c_err) x (m + dm) g."""
        lx, ly, lz = rotation.dot(self._load_com).tolist()
        gx, gy, gz = self._load_weight_xyz
        fx, fy, fz = self._load_force_xyz
        return np.array([fx, fy, fz, -(ly * gz - lz * gy), -(lz * gx - lx * gz),
                         -(lx * gy - ly * gx)])

    def _offset_step(self, dt_s: float) -> tuple[float, np.ndarray]:
        """The offsets' Ornstein-Uhlenbeck step over dt_s: decay a = dt / T and the spread
        sqrt(2 a) sigma (7,) of its innovation (kept per dt)."""
        a = dt_s / self.model.offset_time_constant_s
        terms = self._offset_terms[dt_s] = (a, math.sqrt(2.0 * a) * self._offset_std)
        return terms

    def pseudo_inverse(self, jacobian: np.ndarray) -> np.ndarray:
        """(J^T)^+ (6, 7), damped near a singularity; sets ``last_damping`` (lambda)."""
        m = self.model
        u, s, vt = small_linalg.svd(jacobian)                          # J = U S V^T, (6,6,7)
        s_min = float(s[-1])
        lam2 = 0.0
        if s_min < m.singular_threshold:
            lam2 = m.damping_max ** 2 * (1.0 - (s_min / m.singular_threshold) ** 2)
        self.last_damping = math.sqrt(lam2)
        # J^T = V S U^T, its damped inverse U diag(s / (s^2 + lam2)) V^T
        return (u * (s / (s * s + lam2))).dot(vt)

    def measure(self, q, dt_s: float, rotation: np.ndarray | None = None):
        """The sample (see the class docstring); ``rotation`` (3, 3) is the cube's true
        rotation now (default: the one of the last ``update``)."""
        self._flush()
        if rotation is not None:
            self._rotation = rotation
        m, rng = self.model, self.rng
        a, spread = self._offset_terms.get(dt_s) or self._offset_step(dt_s)
        self._offset += -a * self._offset + spread * rng.standard_normal(7)
        jac = self._jacobian
        tau = self._filtered + self._offset + jac.T.dot(self.load_wrench(self._rotation))
        wrench_world = self.pseudo_inverse(jac).dot(tau)
        q_meas = np.asarray(q, dtype=float) + m.encoder_noise_rad * rng.standard_normal(7)
        if m.encoder_resolution_rad > 0.0:
            res = m.encoder_resolution_rad
            q_meas = np.rint(q_meas / res) * res          # round half to even, as np.round
        position, rot = self.kinematics.tool_pose(q_meas)
        wrench = wrench_world.reshape(2, 3).dot(rot).ravel()      # [R^T f, R^T t]
        valid = bool(np.isfinite(wrench).all())
        return wrench, position, quaternion_from_rotation(rot), valid


def chain_of(urdf_path: str | Path) -> list:
    """``urdf_chain`` of a URDF file."""
    return urdf_chain(Path(urdf_path).read_text())
