"""A lean Cartesian impedance controller in torque mode for the simulated arm.

    tau = J^T [K_t (p_d - p) - D_t v ;  K_R e_R - D_R w]          task wrench at the cube centre
        + (I - J^T Lambda J M^-1) (K_n (q_0 - q) - D_n qdot)       dynamically consistent posture
        + ID(q, qdot, 0)                                         gravity + Coriolis (cube included)

with J (6, 7) the Jacobian of the cube centre, M (7, 7) the mass matrix, Lambda = (J M^-1 J^T)^-1,
e_R the rotation vector of R_d R^T (world frame). Rotational stiffness and damping are per axis of
the cube frame, with the flange axis (link 7's z, which joint 7 turns) softer and much less damped:
joint 7 and the cube have only about 0.0015 kg m^2 about that axis, so equal damping would make
joint 7 run away at 500 Hz control (docs/architecture.md, "Simulator facts").

PyBullet's dynamics calls take Python lists (numpy arrays segfault pybullet 3.2.7 with numpy 2).
This module imports no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from cf_recognition.core.features import quaternion_product
from cf_sim_bridge import small_linalg
from cf_sim_bridge.scene import FLANGE_AXIS_IN_CUBE, CornerScene


@dataclass(frozen=True)
class ImpedanceGains:
    """Stiffness (N/m, N m/rad) and damping (N s/m, N m s/rad) of the impedance controller."""

    translational_stiffness: float = 2000.0
    translational_damping: float = 90.0
    rotational_stiffness: float = 100.0
    rotational_damping: float = 1.5
    flange_rotational_stiffness: float = 30.0
    flange_rotational_damping: float = 0.25
    nullspace_stiffness: float = 8.0
    nullspace_damping: float = 0.8


class ImpedanceController:
    """Computes joint torques (list of 7) that pull the cube frame towards a set-point pose.

    ``q_posture`` (7,) is the null-space posture the elbow is drawn to. The slowly varying parts
    — the null-space projector (from the mass matrix) and the rotational gains turned into the
    world frame — are refreshed every ``refresh_every`` calls (5 at 500 Hz: every 10 ms, while
    the cube turns by well under a degree); Jacobian, velocities, errors and gravity/Coriolis
    compensation are fresh at every call.
    """

    def __init__(self, scene: CornerScene, gains: ImpedanceGains, q_posture,
                 refresh_every: int = 5):
        self.scene = scene
        self.gains = gains
        g = gains
        u = FLANGE_AXIS_IN_CUBE.reshape(3, 1)
        uu = u @ u.T
        eye = np.eye(3)
        # per-axis rotational gains in the cube frame (flange axis soft)
        self._k_rot_cube = g.rotational_stiffness * (eye - uu) + g.flange_rotational_stiffness * uu
        self._d_rot_cube = g.rotational_damping * (eye - uu) + g.flange_rotational_damping * uu
        self._q_posture = np.asarray(q_posture, dtype=float)
        self._posture = self._q_posture.tolist()
        self._nullspace_gains = (float(g.nullspace_stiffness), float(g.nullspace_damping))
        self._zeros = [0.0] * len(scene.joints)
        self._refresh_every = int(refresh_every)
        self._calls = 0
        self._stiffness = np.zeros((6, 6))      # world frame, refreshed
        self._damping = np.zeros((6, 6))
        self._stiffness[:3, :3] = g.translational_stiffness * eye
        self._damping[:3, :3] = g.translational_damping * eye
        self._projector = np.eye(len(scene.joints))
        self._eye = np.eye(len(scene.joints))
        self.last_error_m = 0.0
        #: the Jacobian (6, 7) of the cube centre and the joint velocities (7,) of the last call
        #: (the joint-torque FRI model reuses them rather than asking PyBullet again)
        self.last_jacobian = np.zeros((6, len(scene.joints)))
        self.last_qdot = np.zeros(len(scene.joints))

    def _refresh(self, q, jac: np.ndarray, rotation: np.ndarray) -> None:
        sc = self.scene
        # ndarray.dot: the same BLAS calls as the @ operator (identical results), without the
        # ufunc dispatch, on this per-step path
        self._stiffness[3:, 3:] = rotation.dot(self._k_rot_cube).dot(rotation.T)
        self._damping[3:, 3:] = rotation.dot(self._d_rot_cube).dot(rotation.T)
        # N = I - J^T Lambda J M^-1 with Lambda = (J M^-1 J^T)^-1; M symmetric: J M^-1 = A^T
        mass = np.array(pb.calculateMassMatrix(sc.robot, q, physicsClientId=sc.client))
        m_inv_jt = small_linalg.solve(mass, jac.T)                           # (7, 6)
        lam = small_linalg.inv(jac.dot(m_inv_jt))                           # (6, 6)
        self._projector = self._eye - jac.T.dot(lam).dot(m_inv_jt.T)

    @property
    def refresh_due(self) -> bool:
        """Whether the next ``torques`` call refreshes the slowly varying parts (and so needs
        the cube's rotation)."""
        return self._calls % self._refresh_every == 0

    def torques(self, position_d, quaternion_d, position, quaternion, rotation,
                q: list[float] | None = None, qd: list[float] | None = None) -> list[float]:
        """Joint torques (N m) for the set-point (position_d (3,) m, quaternion_d (x, y, z, w)),
        given the cube frame's current pose: position (3,), quaternion (4,), rotation (3, 3)
        (only read when ``refresh_due``; may be None otherwise), and the joint positions and
        velocities as lists (read from PyBullet when not given)."""
        sc = self.scene
        c, robot = sc.client, sc.robot
        if q is None or qd is None:
            q, qd = sc.joint_state()
        lin, ang = pb.calculateJacobian(robot, sc.cube_link, [0.0, 0.0, 0.0], q, self._zeros,
                                        self._zeros, physicsClientId=c)
        jac = np.array(lin + ang)                                    # (6, 7)
        if self._calls % self._refresh_every == 0:
            self._refresh(q, jac, rotation)
        self._calls += 1
        bias = pb.calculateInverseDynamics(robot, q, qd, self._zeros, physicsClientId=c)
        qd_a = np.array(qd)
        self.last_jacobian, self.last_qdot = jac, qd_a
        twist = jac.dot(qd_a)                                        # (6,) v, w in world

        # rotation error e_R = rotation vector of R_d R^T, from q_d * q^-1 (world frame)
        ex, ey, ez, ew = quaternion_product(
            quaternion_d, (-quaternion[0], -quaternion[1], -quaternion[2], quaternion[3]))
        if ew < 0.0:
            ex, ey, ez, ew = -ex, -ey, -ez, -ew
        sin_half = math.sqrt(ex * ex + ey * ey + ez * ez)
        scale = 2.0 * math.atan2(sin_half, ew) / sin_half if sin_half > 1e-12 else 2.0
        ep0 = position_d[0] - position[0]
        ep1 = position_d[1] - position[1]
        ep2 = position_d[2] - position[2]
        self.last_error_m = math.sqrt(ep0 * ep0 + ep1 * ep1 + ep2 * ep2)
        error = np.array([ep0, ep1, ep2, scale * ex, scale * ey, scale * ez])
        wrench = self._stiffness.dot(error) - self._damping.dot(twist)
        # the element-wise parts as floats (the same IEEE operations as numpy's, in the same
        # order: the torques are identical), the products with numpy
        kn, dn = self._nullspace_gains
        tau0 = np.array([kn * (p - a) - dn * b for p, a, b in zip(self._posture, q, qd)])
        return [a + b + c for a, b, c in zip(jac.T.dot(wrench).tolist(),
                                             self._projector.dot(tau0).tolist(), bias)]
