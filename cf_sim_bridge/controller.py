"""A lean Cartesian impedance controller in torque mode for the simulated arm.

    tau = J^T [K_t (p_d - p) - D_t v ;  K_R e_R - D_R w]          task wrench at the cube centre
        + (I - J^T Lambda J M^-1) (K_n (q_0 - q) - D_n qdot)       dynamically consistent posture
        + ID(q, qdot, 0)                                         gravity + Coriolis (cube included)

with J (6, 7) the Jacobian of the cube centre, M (7, 7) the mass matrix, Lambda = (J M^-1 J^T)^-1,
e_R the rotation vector of R_d R^T (world frame). Rotational stiffness and damping are per axis of
the cube frame, with the flange axis (link 7's z, which joint 7 turns) softer and much less damped:
joint 7 and the cube have only about 0.0015 kg m^2 about that axis, so equal damping would make
joint 7 run away at 500 Hz control (DESIGN.md, facts measured here).

PyBullet's dynamics calls take Python lists (numpy arrays segfault pybullet 3.2.7 with numpy 2).
This module imports no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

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

    ``q_posture`` (7,) is the null-space posture the elbow is drawn to.
    """

    def __init__(self, scene: CornerScene, gains: ImpedanceGains, q_posture):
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
        self._zeros = [0.0] * len(scene.joints)
        self.last_error_m = 0.0

    def torques(self, position_d, quaternion_d) -> list[float]:
        """Joint torques (N m) for the set-point (position (3,) m, quaternion (x, y, z, w))."""
        sc, g = self.scene, self.gains
        c, robot = sc.client, sc.robot
        q, qd = sc.joint_state()
        st = pb.getLinkState(robot, sc.cube_link, computeForwardKinematics=1,
                             physicsClientId=c)
        pos, quat = st[4], st[5]
        lin, ang = pb.calculateJacobian(robot, sc.cube_link, [0.0, 0.0, 0.0], q, self._zeros,
                                        self._zeros, physicsClientId=c)
        jac = np.array(lin + ang)                                    # (6, 7)
        mass = np.array(pb.calculateMassMatrix(robot, q, physicsClientId=c))
        bias = pb.calculateInverseDynamics(robot, q, qd, self._zeros, physicsClientId=c)
        qd_a = np.array(qd)
        twist = jac @ qd_a                                           # (6,) v, w in world

        # rotation error e_R = rotation vector of R_d R^T, from q_d * q^-1 (world frame)
        x1, y1, z1, w1 = quaternion_d
        x2, y2, z2, w2 = -quat[0], -quat[1], -quat[2], quat[3]
        ex = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        ey = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        ez = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        ew = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        if ew < 0.0:
            ex, ey, ez, ew = -ex, -ey, -ez, -ew
        sin_half = math.sqrt(ex * ex + ey * ey + ez * ez)
        scale = 2.0 * math.atan2(sin_half, ew) / sin_half if sin_half > 1e-12 else 2.0
        rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        k_rot = rot @ self._k_rot_cube @ rot.T
        d_rot = rot @ self._d_rot_cube @ rot.T
        ep = (position_d[0] - pos[0], position_d[1] - pos[1], position_d[2] - pos[2])
        self.last_error_m = math.sqrt(ep[0] ** 2 + ep[1] ** 2 + ep[2] ** 2)
        kt, dt = g.translational_stiffness, g.translational_damping
        wrench = np.empty(6)
        wrench[:3] = [kt * ep[0], kt * ep[1], kt * ep[2]]
        wrench[:3] -= dt * twist[:3]
        wrench[3:] = k_rot @ [scale * ex, scale * ey, scale * ez] - d_rot @ twist[3:]

        # dynamically consistent null-space projection of the posture torque
        m_inv = np.linalg.inv(mass)
        j_minv = jac @ m_inv
        lam = np.linalg.inv(j_minv @ jac.T)
        tau0 = g.nullspace_stiffness * (self._q_posture - q) - g.nullspace_damping * qd_a
        tau = jac.T @ (wrench - lam @ (j_minv @ tau0)) + tau0
        return (tau + bias).tolist()
