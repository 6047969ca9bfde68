"""Inertial sensors on the arm and the measured channels (``docs/experiment-file.md``, "Measured channels").

An IMU is mounted on a segment with an offset (m, in the frame of the segment's proximal
joint, see :mod:`pilotdyn.model.mechanism`) and an orientation (sensor axes to that joint frame).
From the mechanism's motion relative to the seat frame and the seat's own translation it
gives, per sample:

* ``position``         sensor origin, world frame, m;
* ``orientation``      unit quaternion (w, x, y, z), sensor to world;
* ``specific_force``   ``R^T (a - g)``, sensor axes, m/s^2 (what an accelerometer reads);
* ``angular_velocity`` sensor axes, rad/s (what a gyroscope reads).

The seat frame's axes are the world's (the seat only translates), so orientations and
angular velocities relative to the seat are absolute, and absolute accelerations are
relative ones plus the seat's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from ..errors import ConfigurationError, ScenarioError
from .kinematics import BatchKinematics
from .mechanism import Mechanism

__all__ = ["ImuMount", "ImuChannels", "add_imu_frames", "sensor_placement", "imu_channels", "default_mounts",
           "quaternion_wxyz", "rotation_vector_of", "SEGMENTS"]

SEGMENTS = ("upper_arm", "forearm", "hand")


@dataclass(frozen=True)
class ImuMount:
    """Where an IMU sits.

    Attributes
    ----------
    name : str
        Channel name (``upper_arm``, ``forearm``).
    segment : str
        The body carrying the sensor: ``upper_arm``, ``forearm`` or ``hand`` (pilotdyn's
        names, accepted by every mechanism), or a body of an OpenSim arm model
        (:mod:`pilotdyn.model.osim_arm`); checked against the mechanism by
        :func:`add_imu_frames`.
    offset : ndarray of shape (3,)
        m, sensor origin in the segment's body frame (for pilotdyn's own mechanism the frame
        of the joint that carries the segment, x along the segment).
    rotation : ndarray of shape (3,)
        rad, rotation vector of the sensor axes relative to that body frame.
    """

    name: str
    segment: str
    offset: np.ndarray
    rotation: np.ndarray = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.segment, str) or not self.segment:
            raise ScenarioError(f"sensors.{self.name}.segment must name a body, got {self.segment!r}")
        for field in ("offset", "rotation"):
            v = np.asarray(getattr(self, field), dtype=float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ScenarioError(f"sensors.{self.name}.{field} must be 3 finite numbers")
            object.__setattr__(self, field, v)

    @property
    def rotation_matrix(self) -> np.ndarray:
        """Sensor axes to the segment's body frame, (3, 3): columns are the sensor axes."""
        return Rotation.from_rotvec(self.rotation).as_matrix()


def rotation_vector_of(matrix, where: str) -> np.ndarray:
    """Rotation vector (rad, shape (3,)) of a sensor orientation given as a 3x3 matrix.

    Parameters
    ----------
    matrix : array_like of shape (3, 3)
        Columns are the sensor axes in the body frame (``orientation_in_segment`` of an
        interchange file, ``docs/experiment-file.md``).
    where : str
        What to name in the error (file and attribute).

    Returns
    -------
    ndarray of shape (3,)
        rad, the :attr:`ImuMount.rotation` that gives the same axes.

    Raises
    ------
    ScenarioError
        If the matrix is not a proper rotation to 1e-6.
    """
    R = np.asarray(matrix, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ScenarioError(f"{where} must be a 3x3 matrix of finite numbers, got shape {R.shape}")
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) < 0:
        raise ScenarioError(f"{where} is not a rotation matrix (orthonormal, determinant +1, to 1e-6)")
    return Rotation.from_matrix(R).as_rotvec()


def default_mounts(upper_arm_length: float, forearm_length: float) -> tuple[ImuMount, ImuMount]:
    """MTx positions of Fig. 3: mid upper arm (lateral) and distal forearm (dorsal).

    Parameters
    ----------
    upper_arm_length : float
        m, shoulder to elbow joint centre.
    forearm_length : float
        m, elbow to wrist joint centre.

    Returns
    -------
    (ImuMount, ImuMount)
        ``upper_arm`` at offset ``(0.5 upper_arm_length, 0, 0.045)`` m in the shoulder frame,
        sensor axes those of the frame; ``forearm`` at ``(0.7 forearm_length, 0.035, 0)`` m in
        the elbow frame, sensor axes turned by pi/2 rad about its x (the segment's long axis).
    """
    return (
        ImuMount("upper_arm", "upper_arm", (0.5 * upper_arm_length, 0.0, 0.045), (0.0, 0.0, 0.0)),
        ImuMount("forearm", "forearm", (0.7 * forearm_length, 0.035, 0.0), (np.pi / 2, 0.0, 0.0)),
    )



@dataclass(frozen=True)
class ImuChannels:
    """What one IMU measured, n samples.

    Attributes
    ----------
    position : (n, 3) m, world.      orientation : (n, 4) w,x,y,z sensor to world.
    specific_force : (n, 3) m/s^2, sensor axes.   angular_velocity : (n, 3) rad/s, sensor axes.
    """

    position: np.ndarray
    orientation: np.ndarray
    specific_force: np.ndarray
    angular_velocity: np.ndarray


def add_imu_frames(mechanism: Mechanism, mounts) -> dict:
    """Add one Pinocchio frame per IMU to the mechanism's model.

    Each frame, ``imu_<name>``, is fixed to the joint that carries the mount's segment,
    placed at its ``offset`` (m) and turned by its ``rotation`` (rad) in the segment's body
    frame (``Mechanism.body_placements``; for pilotdyn's own mechanism the joint frame);
    its axes are the sensor axes. A frame already present is reused, so calling this again
    with the same mounts changes nothing.

    Parameters
    ----------
    mechanism : Mechanism
        Its ``model`` receives the frames (modified in place).
    mounts : sequence of ImuMount

    Returns
    -------
    dict of str to int
        Mount name -> Pinocchio frame id.

    Raises
    ------
    ConfigurationError
        If a mount names a body the mechanism does not have.
    """
    model = mechanism.model
    ids = {}
    for mount in mounts:
        jid, placement = sensor_placement(mechanism, mount)
        name = f"imu_{mount.name}"
        if model.existFrame(name):
            ids[mount.name] = model.getFrameId(name)
            continue
        ids[mount.name] = model.addFrame(pin.Frame(name, jid, placement, pin.FrameType.SENSOR))
    return ids


def sensor_placement(mechanism: Mechanism, mount: ImuMount) -> tuple:
    """The joint a sensor moves with and the sensor frame's placement in that joint's frame.

    Parameters
    ----------
    mechanism : Mechanism
    mount : ImuMount
        Its ``offset`` (m) and ``rotation`` are in the segment's body frame
        (``Mechanism.body_placements``, else the joint frame).

    Returns
    -------
    joint : int
        Pinocchio joint id.
    placement : pinocchio.SE3
        Sensor axes and origin (m) in the joint's frame.

    Raises
    ------
    ConfigurationError
        If the mount names a body the mechanism does not have.
    """
    if mount.segment not in mechanism.body_joints:
        raise ConfigurationError(
            f"sensor {mount.name!r} is mounted on body {mount.segment!r}, which the arm model does not "
            f"have (bodies: {', '.join(mechanism.body_joints)})")
    placement = pin.SE3(mount.rotation_matrix, np.asarray(mount.offset, dtype=float))
    if mount.segment in mechanism.body_placements:  # a body frame apart from its joint's (.osim)
        placement = mechanism.body_placements[mount.segment] * placement
    return mechanism.body_joints[mount.segment], placement


def quaternion_wxyz(rotations: np.ndarray, orthonormal: bool = False) -> np.ndarray:
    """Unit quaternions (n, 4) w,x,y,z with a continuous sign, from rotation matrices (n, 3, 3).

    Parameters
    ----------
    rotations : ndarray of shape (n, 3, 3)
        Rotation matrices, one per sample, e.g. sensor to world: columns the rotated frame's
        axes in the reference frame (``docs/conventions.md``).
    orthonormal : bool
        The matrices are rotations to round-off (products of rotation matrices, as the
        kinematics makes them): scipy's checks (determinant, ``R Rᵀ = I`` within 1e-12,
        the nearest rotation of any that fails it) are skipped, about 60 times faster for
        the same quaternions. Default False: any matrix, e.g. a measured one.

    Returns
    -------
    ndarray of shape (n, 4)
        Hamilton quaternions ``(w, x, y, z)``, scalar first, rotating the same way; the sign
        of each sample after the first chosen so that ``q_i . q_{i-1} >= 0``.
    """
    xyzw = Rotation.from_matrix(rotations, assume_valid=orthonormal).as_quat()
    quat = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    flip = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
    quat[1:] *= flip[:, None]
    return quat


def imu_channels(mechanism: Mechanism, frame_ids: dict, q: np.ndarray, v: np.ndarray,
                 a: np.ndarray, seat_position: np.ndarray, seat_acceleration: np.ndarray,
                 gravity: np.ndarray) -> dict:
    """Channels of every IMU along a motion.

    Parameters
    ----------
    mechanism : Mechanism
    frame_ids : dict
        From :func:`add_imu_frames`.
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), rates (rad/s) and accelerations (rad/s^2) relative to the seat.
    seat_position, seat_acceleration : ndarray of shape (n, 3)
        m and m/s^2, world.
    gravity : ndarray of shape (3,)
        m/s^2, world (``(0, 0, -9.80665)`` or zero).

    Returns
    -------
    dict of str to ImuChannels
    """
    # all samples at once (pilotdyn.model.kinematics): the same numbers as Pinocchio's
    # forwardKinematics and LOCAL frame velocity / classical acceleration, sample by sample
    kin = BatchKinematics(mechanism)
    pl = kin.placements(q)
    out = {}
    for name, fid in frame_ids.items():
        joint, local = kin.frame(fid)
        rot, pos = kin.frame_placement(pl, joint, local)
        J = kin.point_jacobian(pl, joint, pos)
        rot_t = np.swapaxes(rot, 1, 2)
        gyro = (rot_t @ (J[:, 3:] @ v[:, :, None]))[:, :, 0]
        acc_world = (J[:, :3] @ a[:, :, None])[:, :, 0] + kin.point_drift(pl, joint, pos, v)
        out[name] = (pos, rot, (rot_t @ acc_world[:, :, None])[:, :, 0], gyro)
    result = {}
    for name, (pos, rot, sf, gyro) in out.items():
        # specific force: relative acceleration + seat acceleration - gravity, in sensor axes
        world_extra = seat_acceleration - gravity[None, :]
        sf = sf + np.einsum("nji,nj->ni", rot, world_extra)
        result[name] = ImuChannels(position=pos + seat_position, orientation=quaternion_wxyz(rot, orthonormal=True),
                                   specific_force=sf, angular_velocity=gyro)
    return result
