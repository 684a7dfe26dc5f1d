"""An FRI-like measurement model: what a KUKA LWR reports every 10 ms, made from the simulation.

Wrench. The true external wrench is the net external wrench on the cube: the sum of the contact
forces (PyBullet's contact points, not its joint force/torque sensor) plus the operator's hand
(``guidance``: the demonstrations are hand-guided, so the hand's force and torque are on the
tool all the time, in free space too), with torques about the cube centre (the TCP), expressed
in the tool frame (the cube's frame). The joint torques cannot tell the hand from a contact:
both are external to the robot's dynamics model. It is load-compensated by construction: the
cube's weight is not in it. The LWR estimates this wrench from its joint torque sensors and
dynamics model, so the reported value, per axis, is

    w_meas = LPF(w_true) + load_error + bias(t) + white noise

- ``LPF``: first-order low-pass, time constant ``lowpass_time_constant_s`` (15 ms), updated at
  the control rate — the estimate's lag and its smoothing of contact transients;
- ``load_error``: the weight of ``load_mass_error_kg`` (a load-model error of 30 g), which the
  compensation misses; it turns with the tool, so it changes with orientation;
- ``bias(t)``: a slowly varying offset, an Ornstein-Uhlenbeck process with stationary standard
  deviation ``force_bias_n`` / ``torque_bias_nm`` and correlation time ``bias_time_constant_s``,
  drawn fresh for each run (sensor drift, model error);
- white noise, standard deviation ``force_noise_n`` (1 N) / ``torque_noise_nm`` (0.1 N m) per
  axis and sample.

Pose. The measured tool pose is the cube frame's true pose with independent Gaussian noise:
``position_noise_m`` (0.2 mm) per axis and a rotation of ``orientation_noise_rad`` (1 mrad,
0.06 deg) per axis, applied in the tool frame. Wrench and pose carry one stamp.

All randomness comes from the ``numpy.random.Generator`` passed in, so a seed gives one run.
This module imports no rclpy and no PyBullet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FriNoiseModel:
    """Parameters of the measurement model (see the module docstring)."""

    force_noise_n: float = 1.0
    torque_noise_nm: float = 0.1
    force_bias_n: float = 0.5
    torque_bias_nm: float = 0.05
    bias_time_constant_s: float = 20.0
    lowpass_time_constant_s: float = 0.015
    load_mass_error_kg: float = 0.03
    position_noise_m: float = 2.0e-4
    orientation_noise_rad: float = 1.0e-3


GRAVITY_M_S2 = 9.81


class FriEstimator:
    """Turns true contact wrenches and poses into FRI-like measurements.

    ``update(wrench_tool, dt_s)`` feeds the true wrench (6,) in the tool frame at the control
    rate; ``measure(position, quaternion_xyzw, rotation, dt_s)`` returns one sample: wrench (6,),
    position (3,), quaternion (4,) (unit, w >= 0 not enforced), advancing the bias by dt_s.
    """

    def __init__(self, model: FriNoiseModel, rng: np.random.Generator):
        self.model = model
        self.rng = rng
        self._filtered = np.zeros(6)
        self._bias_std = np.array([model.force_bias_n] * 3 + [model.torque_bias_nm] * 3)
        self._noise_std = np.array([model.force_noise_n] * 3 + [model.torque_noise_nm] * 3)
        self._bias = rng.standard_normal(6) * self._bias_std
        self._load_weight_world = np.array([0.0, 0.0, -model.load_mass_error_kg * GRAVITY_M_S2])

    def update(self, wrench_tool: np.ndarray, dt_s: float) -> None:
        alpha = dt_s / (self.model.lowpass_time_constant_s + dt_s)
        self._filtered += alpha * (wrench_tool - self._filtered)

    def measure(self, position, quaternion_xyzw, rotation: np.ndarray, dt_s: float):
        m, rng = self.model, self.rng
        a = dt_s / m.bias_time_constant_s
        self._bias += -a * self._bias + math.sqrt(2.0 * a) * self._bias_std * rng.standard_normal(6)
        wrench = self._filtered + self._bias + self._noise_std * rng.standard_normal(6)
        wrench[:3] += rotation.T @ self._load_weight_world
        position = np.asarray(position, dtype=float) + m.position_noise_m * rng.standard_normal(3)
        # small rotation in the tool frame: q_meas = q * dq
        half = 0.5 * m.orientation_noise_rad * rng.standard_normal(3)
        x1, y1, z1, w1 = quaternion_xyzw
        x2, y2, z2 = half
        w2 = 1.0
        q = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                      w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                      w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
        return wrench, position, q / math.sqrt(float(q @ q))
