"""The operator's hand on the robot: the guidance wrench of a hand-guided demonstration.

The paper's demonstrations are taught by human guidance (its Figure 1a): an operator's hand is
on the tool the whole time, so the wrench the LWR estimates from its joint torques (what the FRI
reports) contains the hand's force and torque as well as the contact wrench — even in free
space it is not zero. The simulator keeps its impedance controller doing the tracking and the
pressing (the scripted set-points stand for the operator's intended motion) and models the hand
as an extra wrench on the cube, applied in the physics at every step (so the contact forces and
the cube's motion feel it) and added to the contact wrench in the FRI estimate.

The hand grips the tool: its force acts at the cube centre (the TCP), its torque on the cube.
World frame, per control step, with ramp(t) a minimum-jerk ramp over the settling before t = 0:

    F_h(t) = ramp(t) sum over world axes i of e_i [ s_i(t) (D_v v_i(t) + f_i(t)) + p_i(t) ]
    T_h(t) = ramp(t) [ D_w w(t) + t_r(t) ]

- ``D_v v`` (``guidance_push_n_s_per_m``, 60 N s/m: 3 N at 5 cm/s): the hand pushes along the
  motion it demonstrates, like a human driving an admittance (hand-guiding virtual dampings
  are some 20-100 N s/m); v the set-point velocity. ``D_w w`` (``guidance_turn_nm_s_per_rad``,
  0.5 N m s/rad: 0.15 N m at 0.3 rad/s) the same for turning, w the set-point's angular
  velocity. Both from differences of consecutive set-points (the plan is smooth, C2).
- ``f_i(t)``, ``t_r(t)``: the hand's slow random force and torque (grip, posture, tremor-to-
  drift band), per world axis a sum of ``GUIDANCE_TERMS`` sinusoids with random phases and
  periods log-uniform in ``guidance_period_s`` (0.5-3 s), scaled to an RMS of
  ``guidance_force_n`` (1.5 N) / ``guidance_torque_nm`` (0.08 N m) per axis; the peak is at
  most the sum of the amplitudes, <= sqrt(2 GUIDANCE_TERMS) = 3.5 times the RMS.
- ``s_i(t)`` in [0, 1]: near a plane the hand steadies its motion along the plane's normal —
  a human approaching a surface slows down — so along that axis the velocity and random terms
  fade out linearly over the last ``NEAR_PLANE_M`` (10 mm) of clearance (the cube's, from its
  pose). Without it the hand could push the cube onto a plane and off again while it hovers
  just above it before a press.
- ``p_i(t)``: while the cube touches a plane that the current segment presses, the hand helps
  hold the contact: a push into the plane of ``guidance_press_fraction`` (0.2) of the plane's
  force set-point, varying by +-``PUSH_VARIATION`` (0.5) of itself (another sinusoid sum),
  low-pass filtered (``PUSH_TIME_CONSTANT_S``, 0.15 s) as it starts and ends. It never pulls.

What the FRI then shows. Its estimate is the net external wrench on the cube, contact plus hand.
In free space that is the hand's wrench (the controller's spring balances it: the cube leads
or lags its set-point by F_h / K, 0.75 mm per 1.5 N at K = 2000 N/m). In a contact, statically
the net external wrench equals the controller's spring wrench, so a hand force along a direction
the contact blocks (the push into a plane, a tangential force that friction holds, a torque a
face resists) goes into the contact force and not into the estimate; it shows along the
directions the contact leaves free (sliding, tilting about a vertex or an edge) and in
transients. That is the physics of any joint-torque-based estimate on a stiffly held tool
(the joints feel only the net external wrench on the links beyond them), not a shortcut.

``guidance_force_n: 0`` in a task's ``variation`` turns the operator off altogether (a
hands-off scripted run; the other ``guidance_*`` keys are then ignored). All randomness comes
from the generator passed in; this module imports no rclpy.
"""
from __future__ import annotations

import math

import numpy as np

from cf_sim_bridge.scene import PLANE_NORMALS

#: sinusoids per axis of the random hand force and torque and of the push's variation
GUIDANCE_TERMS = 6
#: the hand's push into a pressed plane follows the force set-point through this low-pass (s)
PUSH_TIME_CONSTANT_S = 0.15
#: the push varies by +- this fraction of itself
PUSH_VARIATION = 0.5
#: within this clearance of a plane the hand's motion along its normal fades out (m)
NEAR_PLANE_M = 0.01


def _sinusoid_sum(rng: np.random.Generator, t_s: np.ndarray, n_axes: int, rms: float,
                  period_s) -> np.ndarray:
    """(len(t_s), n_axes) sums of GUIDANCE_TERMS sinusoids per axis, each axis scaled to the
    given RMS (amplitudes a_j: sqrt(sum a_j^2 / 2) = rms), periods log-uniform in period_s."""
    lo, hi = (math.log(float(p)) for p in period_s)
    out = np.empty((t_s.size, n_axes))
    for i in range(n_axes):
        omega = 2.0 * math.pi / np.exp(rng.uniform(lo, hi, GUIDANCE_TERMS))
        phase = rng.uniform(0.0, 2.0 * math.pi, GUIDANCE_TERMS)
        weight = rng.uniform(0.5, 1.0, GUIDANCE_TERMS)
        amplitude = weight * (rms * math.sqrt(2.0) / float(np.linalg.norm(weight)))
        out[:, i] = np.sin(np.outer(t_s, omega) + phase) @ amplitude
    return out


class OperatorGuidance:
    """The operator's wrench on the cube over one run, one value per control step.

    ``var`` is the merged variation mapping (tasks.GUIDED_VARIATION keys), ``dt_s`` the control
    period, ``n_settle`` control steps before t = 0 (the ramp-in) and ``n_steps`` after it.
    ``wrench(k, v, w, force_set_n, in_contact)`` returns the hand's force (3,) N and torque (3,)
    N m in the world frame at control step k (0 = the first settling step) as two lists, given
    the set-point's velocity v (3,) m/s and angular velocity w (3,) rad/s, the current segment's
    force set-point per plane (3,) N (0 = at a gap) and whether the cube touches each plane now
    (3,) bool; call it once per control step, in order (the push is filtered). ``enabled`` is
    False when ``guidance_force_n`` is 0; then the wrench is always zero.
    """

    def __init__(self, var: dict, rng: np.random.Generator, dt_s: float, n_settle: int,
                 n_steps: int, corner_m, cube_side_m: float):
        self.enabled = float(var['guidance_force_n']) > 0.0
        self.push_n_s_per_m = float(var['guidance_push_n_s_per_m'])
        self.turn_nm_s_per_rad = float(var['guidance_turn_nm_s_per_rad'])
        self.press_fraction = float(var['guidance_press_fraction'])
        self._alpha = dt_s / (PUSH_TIME_CONSTANT_S + dt_s)
        self._push_n = [0.0, 0.0, 0.0]        # the push into each plane, low-pass filtered
        self._corner = [float(c) for c in corner_m]
        self._half_side_m = 0.5 * float(cube_side_m)
        # world axis and sign of the push into each plane (minus its outward normal)
        self._axes = [int(np.flatnonzero(PLANE_NORMALS[k])[0]) for k in range(3)]
        self._into = [-float(PLANE_NORMALS[k][a]) for k, a in enumerate(self._axes)]
        n = n_settle + n_steps + 1
        if not self.enabled:
            self.push_n_s_per_m = self.turn_nm_s_per_rad = self.press_fraction = 0.0
            self._table = np.zeros((n, 10))
            return
        t_s = (np.arange(n) - n_settle) * dt_s
        period = var['guidance_period_s']
        force = _sinusoid_sum(rng, t_s, 3, float(var['guidance_force_n']), period)
        torque = _sinusoid_sum(rng, t_s, 3, float(var['guidance_torque_nm']), period)
        variation = _sinusoid_sum(rng, t_s, 3, 1.0, period)
        # the push's variation factor 1 + v(t): scaled to peak at PUSH_VARIATION
        variation *= PUSH_VARIATION / np.maximum(np.abs(variation).max(axis=0), 1e-12)
        x = np.clip((t_s + n_settle * dt_s) / max(n_settle * dt_s, 1e-9), 0.0, 1.0)
        ramp = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
        # per step: random force (3) and torque (3), ramped; push factor (3); ramp (1)
        self._table = np.column_stack([force * ramp[:, None], torque * ramp[:, None],
                                       1.0 + variation, ramp])

    def gaps_m(self, centre, rotation) -> list[float]:
        """Clearance (m, negative when penetrating) of the cube from each plane, from its centre
        (3,) and rotation (3, 3): the cube's support along the plane's axis is half its side
        times the row sum of |R|."""
        out = []
        for plane, axis in enumerate(self._axes):
            row = rotation[axis]
            extent = self._half_side_m * (abs(row[0]) + abs(row[1]) + abs(row[2]))
            out.append(-self._into[plane] * (centre[axis] - self._corner[axis]) - extent)
        return out

    def wrench(self, k: int, velocity, angular_velocity, force_set_n, in_contact, gaps_m
               ) -> tuple[list, list]:
        """Hand force [fx, fy, fz] (N) and torque [tx, ty, tz] (N m), world frame, at step k."""
        row = self._table[k].tolist()
        ramp = row[9]
        dv, dw = self.push_n_s_per_m * ramp, self.turn_nm_s_per_rad * ramp
        force = [row[0] + dv * velocity[0], row[1] + dv * velocity[1], row[2] + dv * velocity[2]]
        a = self._alpha
        for plane in range(3):
            # near a plane the hand steadies its motion along the plane's normal (its random and
            # velocity terms fade out over the last NEAR_PLANE_M, so it cannot knock a contact
            # on or off), and once the cube touches a plane it is pressing, it pushes into it
            fade = min(max(gaps_m[plane] / NEAR_PLANE_M, 0.0), 1.0)
            target = (self.press_fraction * force_set_n[plane]
                      if in_contact[plane] and force_set_n[plane] > 0.0 else 0.0)
            push = self._push_n[plane] = self._push_n[plane] + a * (target - self._push_n[plane])
            axis = self._axes[plane]
            force[axis] = fade * force[axis] + self._into[plane] * push * row[6 + plane] * ramp
        return force, [row[3] + dw * angular_velocity[0], row[4] + dw * angular_velocity[1],
                       row[5] + dw * angular_velocity[2]]
