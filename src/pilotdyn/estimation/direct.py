"""The ``direct`` motion (ID): joint coordinates straight from the measured orientations.

No kinematic inversion and no closure: each joint's coordinates come from the relative
orientation of the frames on its two sides (the paper's "ID", Section 4.4;
``--motion direct``, ``docs/cli.md``). Frames and signs are those of ``docs/conventions.md`` and
:mod:`pilotdyn.model.mechanism`; ``R_shoulder``, ``R_elbow``, ``R_wrist``, ``R_grip``, ``R_hinge``
below are the joint frames of the initial configuration (``Mechanism.pose``), joint frame to
seat frame, and ``M_s`` a sensor's mounting rotation (sensor axes to its segment's joint
frame). The seat frame only translates, so a sensor's world orientation ``world_R_sensor`` is
also its orientation relative to the seat.

* **shoulder** (x, y, z): the upper-arm frame is ``world_R_ua = world_R_sensor M_s^T``; then
  ``R_shoulder^T world_R_ua = Rx(q0) Ry(q1) Rz(q2)``, intrinsic X-Y-Z angles;
* **elbow** (z): ``ua_R_fa = world_R_ua^T world_R_fa`` against its initial value
  ``R_shoulder^T R_elbow``; the rotation about z closest to the measured relative rotation
  (``atan2(B10 - B01, B00 + B11)``), since noise makes it not exactly a z rotation;
* **wrist** (x, y) and the **grip** rotation: the hand carries no sensor. The hand grasps the
  handle (it may only turn about the handle axis, the grip coordinate), and the handle turns
  with the collective, whose angle is measured. So the forearm-to-handle rotation, known from
  the forearm sensor and the collective angle, ``world_R_fa^T R_hinge Rz(q7) R_hinge^T R_grip``,
  equals ``R_elbow^T R_wrist Rx(q4) Ry(q5) X Rx(q6)`` with ``X = R_wrist^T R_grip``: three
  angles for a three-parameter rotation, solved exactly as Davenport angles about the wrist x,
  the wrist y and the handle axis (mutually orthogonal in sequence, see
  :func:`_wrist_and_grip`). No assumption beyond the grasp itself; the grip angle is part of
  the result;
* **collective** (q7): the collective sensor.

Rates and accelerations are the first and second derivatives of the quintic interpolating
spline through the coordinates (:func:`scipy.interpolate.make_interp_spline`, ``k=5``, not-a-knot
ends). Measured on noise-free ``table6`` (15 s at 200 Hz, first second left out, current
default geometry), the RMS error of its accelerations is 1.5e-4 (shoulder z, collective) to
7.3e-4 (grip) of each coordinate's RMS acceleration; with the earlier geometry, whose wrist
barely moved, it reached 0.13 on wrist x, and a cubic Savitzky-Golay fit of 5 samples gave
0.9 % to 15 %, of 11 samples 20 % (measured 2026-12-12). The power balance needs accurate accelerations (the
law's power is a small remainder of the inertial power), so no smoothing is applied by
default: the noise of ``pilotdyn.simulation.noise`` is low-passed at 5 Hz, inside the excitation band
(0.2-10 Hz), and a smoother that removed it would remove signal with it.
``smoothing`` > 0 selects :func:`scipy.interpolate.make_smoothing_spline` with that ``lam``
instead. The gyroscopes are not used: they give the rates of the two instrumented segments
only; the hand's rates would still need differentiating.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline, make_smoothing_spline
from scipy.spatial.transform import Rotation

from ..errors import ConfigurationError, ExperimentFileError, ReconstructionError
from ..model.kinematics import closure_residuals
from ..model.mechanism import Mechanism
from .reconstruction import Motion

__all__ = ["direct_motion", "direct_coordinates", "differentiate"]


def _rotations(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3), sensor to world, of quaternions (n, 4) w, x, y, z."""
    return Rotation.from_quat(np.asarray(quat_wxyz, dtype=float)[:, [1, 2, 3, 0]]).as_matrix()


def _mount_of(experiment, name: str):
    for mount in experiment.mounts:
        if mount.name == name:
            return mount
    raise ExperimentFileError(f"the experiment has no mounting record for sensor {name!r} "
                              "(needed by --motion direct)")


def _segment_rotation(experiment, name: str, segment: str) -> np.ndarray:
    """world_R_segment-joint-frame (n, 3, 3) from one IMU's orientation and mounting."""
    if name not in experiment.imus:
        raise ExperimentFileError(f"channel imu/{name}/orientation is missing (needed by --motion direct)")
    mount = _mount_of(experiment, name)
    if mount.segment != segment:
        raise ExperimentFileError(f"sensor {name!r} is mounted on the {mount.segment}, --motion direct "
                                  f"needs it on the {segment}")
    return _rotations(experiment.imus[name].orientation) @ mount.rotation_matrix.T


def _wrist_and_grip(forearm_R_handle: np.ndarray, hand_direction: np.ndarray,
                    mechanism: Mechanism) -> np.ndarray:
    """Wrist x, wrist y and grip angles (n, 3), rad.

    ``hand_direction`` (n, 3) is the unit vector from the wrist centre to the handle point in
    the forearm's joint frame; ``forearm_R_handle`` (n, 3, 3) the handle frame (grip joint
    frame) in the forearm's joint frame. In the wrist frame of the initial configuration
    the hand direction is ``d = Rx(q4) Ry(q5) e_z = (sin q5, -sin q4 cos q5, cos q4 cos q5)``;
    the grip angle is then the rotation about the handle axis closest to
    ``X^T (Rx(q4) Ry(q5))^T R_wrist^T R_elbow forearm_R_handle``, ``X = R_wrist^T R_grip``.
    """
    pose = mechanism.pose
    wrist_R_fa = pose.wrist_frame.T @ pose.elbow_frame
    d = hand_direction @ wrist_R_fa.T
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    q5 = np.arcsin(np.clip(d[:, 0], -1.0, 1.0))
    q4 = np.arctan2(-d[:, 1], d[:, 2])
    wrist = Rotation.from_euler("XY", np.column_stack([q4, q5])).as_matrix()
    X = pose.wrist_frame.T @ pose.grip_frame
    G = X.T @ np.swapaxes(wrist, 1, 2) @ wrist_R_fa @ forearm_R_handle
    q6 = np.arctan2(G[:, 2, 1] - G[:, 1, 2], G[:, 1, 1] + G[:, 2, 2])
    return np.column_stack([q4, q5, q6])


def direct_coordinates(mechanism: Mechanism, experiment) -> np.ndarray:
    """Joint coordinates (n, 8), rad, from the orientations and the collective angle.

    Parameters
    ----------
    mechanism : Mechanism
        The model the experiment belongs to (its initial joint frames, ``Mechanism.pose``).
    experiment : Experiment
        Needs ``imu/upper_arm/orientation``, ``imu/forearm/orientation``, the sensors'
        mounting and ``collective/angle``.

    Returns
    -------
    ndarray of shape (n_samples, 8)
        rad, order of :data:`pilotdyn.model.mechanism.COORDINATES`; the closure is not enforced.

    Raises
    ------
    ConfigurationError
        For an arm model read from an .osim file: its joint axes are its own, the angle
        decompositions here are pilotdyn's (use the kinematic reconstruction).
    """
    if mechanism.pose is None:
        raise ConfigurationError(f"--motion direct needs pilotdyn's own joint frames; with the arm model "
                                 f"{mechanism.source} use --motion kinematic")
    pose = mechanism.pose
    ua = _segment_rotation(experiment, "upper_arm", "upper_arm")
    fa = _segment_rotation(experiment, "forearm", "forearm")
    n = ua.shape[0]
    q = np.empty((n, 8))
    q[:, 0:3] = Rotation.from_matrix(pose.shoulder_frame.T @ ua).as_euler("XYZ")
    # elbow: measured ua_R_fa against its initial value R_shoulder^T R_elbow -> Rz(q3)
    B = (pose.elbow_frame.T @ pose.shoulder_frame) @ np.swapaxes(ua, 1, 2) @ fa
    q[:, 3] = np.arctan2(B[:, 1, 0] - B[:, 0, 1], B[:, 0, 0] + B[:, 1, 1])
    coll = np.asarray(experiment.collective_angle, dtype=float)
    q[:, 7] = coll
    Rc, Rg = pose.hinge_frame, pose.grip_frame
    world_R_handle = Rc @ Rotation.from_rotvec(coll[:, None] * np.array([0.0, 0.0, 1.0])).as_matrix() @ Rc.T @ Rg
    # wrist centre by the open chain from the shoulder (fixed to the seat) through the measured
    # upper-arm and forearm orientations; handle point from the collective angle
    Rs, Re = pose.shoulder_frame, pose.elbow_frame
    elbow = pose.shoulder + ua @ (Rs.T @ (pose.elbow - pose.shoulder))
    wrist = elbow + fa @ (Re.T @ (pose.wrist - pose.elbow))
    hinge = mechanism.cockpit.collective.hinge
    handle = hinge + (Rc @ Rotation.from_rotvec(coll[:, None] * np.array([0.0, 0.0, 1.0])).as_matrix()
                      @ (Rc.T @ (pose.handle - hinge)))
    hand_dir = np.einsum("nji,nj->ni", fa, handle - wrist)   # forearm joint frame
    q[:, 4:7] = _wrist_and_grip(np.swapaxes(fa, 1, 2) @ world_R_handle, hand_dir, mechanism)
    return np.unwrap(q, axis=0)


def differentiate(time: np.ndarray, x: np.ndarray, smoothing: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives by a spline through (or near) the samples.

    Parameters
    ----------
    time : ndarray of shape (n_samples,)
        s, strictly increasing.
    x : ndarray of shape (n_samples, k)
        The signal (e.g. rad).
    smoothing : float
        0 (default): quintic interpolating spline. > 0: cubic smoothing spline
        (:func:`scipy.interpolate.make_smoothing_spline`) with ``lam = smoothing``, per column.

    Returns
    -------
    dx, ddx : ndarray of shape (n_samples, k)
        Unit of ``x`` per s and per s^2.
    """
    time = np.asarray(time, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape[0] != time.shape[0] or x.shape[0] < 8:
        raise ReconstructionError(f"differentiate needs at least 8 samples matching time, got "
                                  f"{x.shape[0]} and {time.shape[0]}")
    if not np.isfinite(smoothing) or smoothing < 0:
        raise ReconstructionError(f"smoothing must be a finite number >= 0, got {smoothing}")
    if smoothing == 0.0:
        spline = make_interp_spline(time, x, k=5)
        return spline(time, 1), spline(time, 2)
    cols = [make_smoothing_spline(time, x[:, j], lam=smoothing) for j in range(x.shape[1])]
    return (np.column_stack([c(time, 1) for c in cols]), np.column_stack([c(time, 2) for c in cols]))


def direct_motion(mechanism: Mechanism, experiment, smoothing: float = 0.0) -> Motion:
    """The ``direct`` motion (ID): coordinates from orientations, derivatives by a spline.

    Parameters
    ----------
    mechanism : Mechanism
    experiment : Experiment
    smoothing : float
        0 (default): quintic interpolating spline; > 0: ``lam`` of a cubic smoothing spline
        (:func:`differentiate`).

    Returns
    -------
    Motion
        ``source='direct'``; ``fit_rms`` holds the closure violation of the coordinates
        (``closure_translation`` m, ``closure_rotation`` rad, RMS over the samples), which
        this route does not enforce.
    """
    q = direct_coordinates(mechanism, experiment)
    v, a = differentiate(experiment.time, q, smoothing)
    res = closure_residuals(mechanism, q)
    fit = {"closure_translation": float(np.sqrt(np.mean(np.sum(res[:, :3] ** 2, axis=1)))),
           "closure_rotation": float(np.sqrt(np.mean(np.sum(res[:, 3:] ** 2, axis=1))))}
    return Motion(time=experiment.time, q=q, v=v, a=a, seat_acceleration=experiment.seat_acceleration,
                  source="direct", fit_rms=fit)
