"""The PyBullet scene: a 7-DOF KUKA arm holding a cube, and a corner of three finite slabs.

Geometry (world frame = robot base frame, metres)::

    corner point C = (cx, cy, cz); free space is x < cx, y < cy, z > cz
    floor   plane z = cz, normal (0, 0, +1)     top face of a horizontal slab
    wall_x  plane x = cx, normal (-1, 0, 0)     the wall in front of the robot
    wall_y  plane y = cy, normal (0, -1, 0)     the wall to its left

The arm is pybullet_data's ``kuka_iiwa/model.urdf`` (the LWR's kinematic family). The cube is
merged into that URDF at run time as a fixed link on link 7 (written to a temporary directory,
mesh paths made absolute, loaded with ``URDF_USE_INERTIA_FROM_FILE``), so gravity compensation,
Jacobian and mass matrix include it. The cube is mounted with the flange axis along its body
diagonal: the cube vertex that points into the corner lies on the flange axis, so the wrist
stays clear of the walls when the cube sits in the corner.

The cube link's frame is the tool frame (TCP): origin at the cube centre, axes along the cube's
face normals. With zero tilt they are parallel to the world axes.

Slabs are softened (contact stiffness 1e5 N/m, damping 1000 N s/m): contact forces without
touch-down spikes at 0.06-0.2 mm penetration (docs/architecture.md, "Simulator facts").
This module imports no rclpy.
"""
from __future__ import annotations

import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

#: the corner's planes, in this order everywhere (labeller, contacts, tasks)
PLANE_NAMES = ('floor', 'wall_x', 'wall_y')
#: outward normals (pointing into free space) of the planes, shape (3, 3)
PLANE_NORMALS = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

N_ARM_JOINTS = 7
#: a contact point without normal force still counts as touching when at most this far apart
TOUCH_DISTANCE_M = 1.0e-4
CUBE_LINK_NAME = 'cube'
#: unit vector, in the cube frame, of the flange axis (link 7's z): the body diagonal whose
#: far vertex points into the corner (+x, +y, -z) when the cube is not tilted
FLANGE_AXIS_IN_CUBE = np.array([1.0, 1.0, -1.0]) / math.sqrt(3.0)


@dataclass(frozen=True)
class SceneConfig:
    """What a scene is built from. Distances in m, masses in kg, friction unitless."""

    corner_m: tuple[float, float, float] = (0.75, 0.45, 0.0)
    #: the stand turned about the vertical axis through the corner (deg); the planes' normals
    #: are then R_z(yaw) PLANE_NORMALS (``plane_normals``)
    corner_yaw_deg: float = 0.0
    cube_side_m: float = 0.07
    cube_mass_kg: float = 0.4
    #: distance from the link-7 frame to the cube centre, along the flange axis
    cube_offset_m: float = 0.10
    lateral_friction: float = 0.5
    slab_extent_m: float = 0.35
    wall_height_m: float = 0.25
    slab_thickness_m: float = 0.02
    contact_stiffness: float = 1.0e5
    contact_damping: float = 1.0e3
    physics_hz: float = 1000.0


def _flange_to_cube_rotation() -> np.ndarray:
    """R_cube_link7 (3, 3): columns are link 7's axes in the cube frame; z = flange axis."""
    z = FLANGE_AXIS_IN_CUBE
    x = np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)     # perpendicular to z, horizontal
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def merged_robot_urdf(config: SceneConfig, out_dir: str | Path) -> Path:
    """Write the arm's URDF with the cube as a fixed link on link 7; return its path.

    The text is pybullet_data's ``kuka_iiwa/model.urdf`` with absolute mesh paths and one
    extra fixed joint + link appended.
    """
    src_dir = Path(pybullet_data.getDataPath()) / 'kuka_iiwa'
    text = (src_dir / 'model.urdf').read_text()
    text = re.sub(r'filename="meshes/', f'filename="{src_dir}/meshes/', text)
    # link 7 -> cube: R_link7_cube = R_cube_link7^T, as URDF fixed-axis roll-pitch-yaw
    r_link7_cube = _flange_to_cube_rotation().T
    rpy = pb.getEulerFromQuaternion(_quaternion_from_matrix(r_link7_cube))
    s, m = config.cube_side_m, config.cube_mass_kg
    inertia = m * s * s / 6.0       # solid cube: isotropic, so its orientation does not matter
    cube = f'''
  <joint name="cube_joint" type="fixed">
    <parent link="lbr_iiwa_link_7"/>
    <child link="{CUBE_LINK_NAME}"/>
    <origin xyz="0 0 {config.cube_offset_m:.6f}" rpy="{rpy[0]:.12f} {rpy[1]:.12f} {rpy[2]:.12f}"/>
  </joint>
  <link name="{CUBE_LINK_NAME}">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="{m:.6f}"/>
      <inertia ixx="{inertia:.9f}" ixy="0" ixz="0" iyy="{inertia:.9f}" iyz="0" izz="{inertia:.9f}"/>
    </inertial>
    <visual>
      <geometry><box size="{s:.6f} {s:.6f} {s:.6f}"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <geometry><box size="{s:.6f} {s:.6f} {s:.6f}"/></geometry>
    </collision>
  </link>
'''
    text = text.replace('</robot>', cube + '</robot>')
    path = Path(out_dir) / 'kuka_iiwa_cube.urdf'
    path.write_text(text)
    return path


def _quaternion_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (3, 3)."""
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0.0:
        w = math.sqrt(1.0 + t) / 2.0
        return ((r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                (r[1, 0] - r[0, 1]) / (4 * w), w)
    i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2.0
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = s / 4.0
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    q[3] = (r[k, j] - r[j, k]) / s
    return tuple(q)


quaternion_from_matrix = _quaternion_from_matrix


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    """R_z (3, 3) of a rotation by yaw_deg about the vertical axis."""
    a = math.radians(float(yaw_deg))
    ca, sa = math.cos(a), math.sin(a)
    return np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])


def matrix_from_quaternion(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w)."""
    return np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)


class CornerScene:
    """A PyBullet world (its own DIRECT client) with the arm, the cube and the corner.

    Attributes: ``client`` (PyBullet client id), ``robot`` (body id), ``cube_link`` (link
    index), ``slabs`` (body ids in PLANE_NAMES order), ``joints`` (the 7 arm joint indices),
    ``config``.
    """

    def __init__(self, config: SceneConfig):
        self.config = config
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(1.0 / config.physics_hz, physicsClientId=c)
        with tempfile.TemporaryDirectory(prefix='cf_sim_') as tmp:
            urdf = merged_robot_urdf(config, tmp)
            #: the arm's URDF as loaded (the FRI model's forward kinematics read its chain)
            self.urdf_text = urdf.read_text()
            self.robot = pb.loadURDF(str(urdf), [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                     flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        n = pb.getNumJoints(self.robot, physicsClientId=c)
        names = [pb.getJointInfo(self.robot, j, physicsClientId=c)[12].decode() for j in range(n)]
        self.cube_link = names.index(CUBE_LINK_NAME)
        self.joints = [j for j in range(n)
                       if pb.getJointInfo(self.robot, j, physicsClientId=c)[2] == pb.JOINT_REVOLUTE]
        assert len(self.joints) == N_ARM_JOINTS
        for link in range(-1, n):
            # no hidden damping: the impedance controller alone shapes the arm's dynamics
            pb.changeDynamics(self.robot, link, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=0.0, physicsClientId=c)
        pb.changeDynamics(self.robot, self.cube_link, lateralFriction=config.lateral_friction,
                          physicsClientId=c)
        # release the default velocity motors so TORQUE_CONTROL acts alone
        pb.setJointMotorControlArray(self.robot, self.joints, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * N_ARM_JOINTS, physicsClientId=c)
        self.slabs = self._build_corner()
        self._slab_index = {body: k for k, body in enumerate(self.slabs)}

    @property
    def plane_normals(self) -> np.ndarray:
        """Outward normals (3, 3) of the planes in the world, PLANE_NAMES order."""
        return PLANE_NORMALS @ yaw_matrix(self.config.corner_yaw_deg).T

    def _build_corner(self) -> list[int]:
        cfg, c = self.config, self.client
        cx, cy, cz = cfg.corner_m
        e, h, t = cfg.slab_extent_m, cfg.wall_height_m, cfg.slab_thickness_m
        # (half extents, centre) of each slab in the stand's own axes; walls stand on the floor
        # and meet at the corner
        boxes = [
            ((e / 2, e / 2, t / 2), (cx - e / 2 + t / 2, cy - e / 2 + t / 2, cz - t / 2)),
            ((t / 2, e / 2, h / 2), (cx + t / 2, cy - e / 2 + t / 2, cz + h / 2)),
            ((e / 2, t / 2, h / 2), (cx - e / 2 + t / 2, cy + t / 2, cz + h / 2)),
        ]
        orientation = pb.getQuaternionFromEuler([0.0, 0.0, math.radians(cfg.corner_yaw_deg)])
        if cfg.corner_yaw_deg:
            # the stand turned about the vertical through the corner
            corner, turn = np.asarray(cfg.corner_m), yaw_matrix(cfg.corner_yaw_deg)
            boxes = [(half, tuple((corner + turn @ (np.asarray(centre) - corner)).tolist()))
                     for half, centre in boxes]
        slabs = []
        for half, centre in boxes:
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
            body = pb.createMultiBody(0.0, shape, -1, basePosition=centre,
                                     baseOrientation=orientation, physicsClientId=c)
            pb.changeDynamics(body, -1, contactStiffness=cfg.contact_stiffness,
                              contactDamping=cfg.contact_damping,
                              lateralFriction=cfg.lateral_friction, physicsClientId=c)
            slabs.append(body)
        return slabs

    # -- state -------------------------------------------------------------------------------
    def reset_joints(self, q) -> None:
        for j, qj in zip(self.joints, q):
            pb.resetJointState(self.robot, j, float(qj), 0.0, physicsClientId=self.client)

    def joint_state(self) -> tuple[list[float], list[float]]:
        """Joint positions (rad) and velocities (rad/s) of the 7 arm joints, as lists."""
        states = pb.getJointStates(self.robot, self.joints, physicsClientId=self.client)
        return [s[0] for s in states], [s[1] for s in states]

    def state(self) -> tuple[tuple, tuple, list[float], list[float]]:
        """Cube (tool) frame position and quaternion (as ``cube_pose``) and the joint positions
        and velocities (as ``joint_state``), read together after a step."""
        c = self.client
        st = pb.getLinkState(self.robot, self.cube_link, computeForwardKinematics=1,
                             physicsClientId=c)
        states = pb.getJointStates(self.robot, self.joints, physicsClientId=c)
        return st[4], st[5], [s[0] for s in states], [s[1] for s in states]

    def cube_pose(self) -> tuple[tuple, tuple]:
        """Cube (tool) frame: position (3,) in m and quaternion (x, y, z, w) in the world."""
        st = pb.getLinkState(self.robot, self.cube_link, computeForwardKinematics=1,
                             physicsClientId=self.client)
        return st[4], st[5]

    def contact_wrench(self, centre=None) -> tuple[np.ndarray, list[bool], bool]:
        """Contact forces on the cube now, from the last step's contact points.

        ``centre`` (3,) is the cube centre now, if the caller has it (read here otherwise).

        Returns (wrench (6,): force in N and torque in N m about the cube centre, both in the
        world frame; in_contact (3,) per plane: whether the cube touches it, i.e. has a
        contact point with a positive normal force or at most TOUCH_DISTANCE_M apart;
        arm_contact: whether any arm link other than the cube touches a slab).
        """
        if centre is None:
            centre = self.cube_pose()[0]
        cx, cy, cz = centre
        fx = fy = fz = tx = ty = tz = 0.0
        in_contact = [False, False, False]
        arm_contact = False
        # one query for the robot's contacts with anything; summed per slab in slab order
        points = pb.getContactPoints(self.robot, physicsClientId=self.client)
        if not points:
            return np.zeros(6), in_contact, arm_contact
        slab_index = self._slab_index
        per_slab: list[list] = [[], [], []]
        for pt in points:
            k = slab_index.get(pt[2])
            if k is not None:
                per_slab[k].append(pt)
        cube = self.cube_link
        for k in range(3):
            for pt in per_slab[k]:
                if pt[3] != cube:
                    arm_contact = arm_contact or pt[9] > 0.0
                    continue
                fn = pt[9]
                if fn <= 0.0:
                    # touching without load (static friction elsewhere carries the force)
                    in_contact[k] = in_contact[k] or pt[8] <= TOUCH_DISTANCE_M
                    continue
                in_contact[k] = True
                n, f1, d1, f2, d2 = pt[7], pt[10], pt[11], pt[12], pt[13]
                # normal on B (the slab) points towards A (the cube); friction force on A is
                # f1 * d1 + f2 * d2 (checked: in static holds the sum balances the controller's
                # spring force to 0.1 N, and with the opposite sign it misses by several N)
                gx = fn * n[0] + f1 * d1[0] + f2 * d2[0]
                gy = fn * n[1] + f1 * d1[1] + f2 * d2[1]
                gz = fn * n[2] + f1 * d1[2] + f2 * d2[2]
                p = pt[5]
                rx, ry, rz = p[0] - cx, p[1] - cy, p[2] - cz
                fx += gx
                fy += gy
                fz += gz
                tx += ry * gz - rz * gy
                ty += rz * gx - rx * gz
                tz += rx * gy - ry * gx
        return np.array([fx, fy, fz, tx, ty, tz]), in_contact, arm_contact

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None
