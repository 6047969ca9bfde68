"""Kinematics of the arm on the collective for many configurations at once (vectorised NumPy).

The reconstruction (:func:`pilotdyn.estimation.reconstruction.reconstruct`) solves one small
problem per sample of a record: 6 000 samples for 30 s at 200 Hz. Pinocchio evaluates one
configuration per call, about 0.5 µs each, but the Python and NumPy work around each call
(array conversions, 14×14 solves) cost a hundred times more. This module evaluates the same
quantities for a whole stack of configurations ``q`` of shape (n, 8) in a few NumPy
operations, from the mechanism's own Pinocchio model (joint placements, axes, frames, the
grasp's 6D constraint), so that each Gauss-Newton iteration of the reconstruction is one
vectorised pass over all samples.

Only what the mechanism uses is supported: revolute joints about a local axis (``RX``,
``RY``, ``RZ``) and one 6D weld ``CONTACT_6D`` in the ``LOCAL`` frame. The results agree with
Pinocchio's ``forwardKinematics``, ``getFrameJacobian(LOCAL_WORLD_ALIGNED)``,
``getFrameClassicalAcceleration``, ``RigidConstraintModel.calc``/``jacobian`` and
``log6``/``log3`` to round-off (``tests/test_model_kinematics.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import ConfigurationError
from .mechanism import Mechanism

__all__ = ["BatchKinematics", "Placements", "batch_kinematics", "cross_rows", "skew", "log3", "closure_residual",
           "closure_residuals"]

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two stacks of 3-vectors (``numpy.cross`` without its overhead,
    the same arithmetic).

    Parameters
    ----------
    a, b : ndarray of shape (..., 3)
        Broadcast against each other.

    Returns
    -------
    ndarray of shape (..., 3)
        ``a × b``.
    """
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def skew(x: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[x×]`` (``[x×] y = x × y``) of a 3-vector or of each row of a stack.

    Parameters
    ----------
    x : ndarray of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    x = np.asarray(x, dtype=float)
    S = np.zeros(x.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -x[..., 2], x[..., 1], -x[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = x[..., 2], -x[..., 1], x[..., 0]
    return S


def _skew_vee(M: np.ndarray) -> np.ndarray:
    """(M - M^T)^∨ / 2 of a stack of 3×3 matrices, shape (n, 3)."""
    return 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1)


def log3(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vectors of a stack of rotation matrices (Pinocchio's ``log3``), and their angles.

    Parameters
    ----------
    R : ndarray of shape (n, 3, 3)
        Rotation matrices (angle below π).

    Returns
    -------
    omega : ndarray of shape (n, 3)
        rad, rotation vector ``θ u``.
    theta : ndarray of shape (n,)
        rad, the angles ``θ``.
    """
    s = _skew_vee(R)                                   # sin(θ) u
    sin_t = np.linalg.norm(s, axis=1)
    cos_t = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    theta = np.arctan2(sin_t, cos_t)
    small = theta < 1e-4
    factor = np.empty_like(theta)
    t2 = theta[small] ** 2
    factor[small] = 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0     # θ / sin θ
    big = ~small
    factor[big] = theta[big] / sin_t[big]
    return factor[:, None] * s, theta


def closure_residual(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``log6`` of a stack of rigid transforms (the closure residual of Pinocchio's 6D weld).

    Parameters
    ----------
    R : ndarray of shape (n, 3, 3)
    p : ndarray of shape (n, 3)
        m.

    Returns
    -------
    ndarray of shape (n, 6)
        ``[V(ω)^-1 p, ω]``: m and rad, the twist whose exponential is ``(R, p)``.
    """
    w, theta = log3(R)
    t2 = theta**2
    small = theta < 1e-3
    coef = np.empty_like(theta)
    coef[small] = 1.0 / 12.0 + t2[small] / 720.0 + t2[small] ** 2 / 30240.0
    big = ~small
    tb = theta[big]
    coef[big] = (1.0 - tb * np.sin(tb) / (2.0 * (1.0 - np.cos(tb)))) / t2[big]
    wxp = cross_rows(w, p)
    v = p - 0.5 * wxp + coef[:, None] * cross_rows(w, wxp)
    return np.concatenate([v, w], axis=1)


@dataclass(frozen=True)
class Placements:
    """World placements of every joint for a stack of configurations.

    Attributes
    ----------
    R : ndarray of shape (njoints, n, 3, 3)
        Joint frame to world (index 0: the universe, identity); joint first, so that each
        joint's stack is contiguous.
    p : ndarray of shape (njoints, n, 3)
        m, joint origins, world (seat) frame.
    axis : ndarray of shape (njoints, n, 3)
        World direction of each joint's axis (zero for the universe).
    """

    R: np.ndarray
    p: np.ndarray
    axis: np.ndarray


class BatchKinematics:
    """Vectorised kinematics of a :class:`~pilotdyn.model.mechanism.Mechanism` (module docstring).

    Parameters
    ----------
    mechanism : Mechanism
        Its Pinocchio model (frames added before construction are known) and constraint.
    """

    def __init__(self, mechanism: Mechanism):
        model = mechanism.model
        self.model = model
        self.nq = model.nq
        self.njoints = model.njoints
        self.parents = [int(model.parents[j]) for j in range(model.njoints)]
        self.axes = [None]
        for j in range(1, model.njoints):
            kind = model.joints[j].shortname()
            if kind not in _AXES or model.joints[j].nq != 1:
                raise ConfigurationError(f"batch kinematics supports revolute joints RX/RY/RZ only, got {kind}")
            self.axes.append(_AXES[kind])
        self.idx_q = [None] + [int(model.joints[j].idx_q) for j in range(1, model.njoints)]
        self.placement_R = np.array([model.jointPlacements[j].rotation for j in range(model.njoints)])
        self.placement_p = np.array([model.jointPlacements[j].translation for j in range(model.njoints)])
        # support: the joints between the universe and each joint, as coordinate indices
        self.support = []
        for j in range(model.njoints):
            chain, i = [], j
            while i != 0:
                chain.append(i)
                i = self.parents[i]
            self.support.append(tuple(reversed(chain)))
        c = mechanism.constraint
        if c.type != pin.ContactType.CONTACT_6D or c.reference_frame != pin.ReferenceFrame.LOCAL:
            raise ConfigurationError("batch kinematics supports one 6D weld in the LOCAL frame only")
        self.j1, self.j2 = int(c.joint1_id), int(c.joint2_id)
        self.c1 = (np.array(c.joint1_placement.rotation), np.array(c.joint1_placement.translation))
        self.c2 = (np.array(c.joint2_placement.rotation), np.array(c.joint2_placement.translation))

    # ------------------------------------------------------------------ placements

    def placements(self, q: np.ndarray) -> Placements:
        """Joint placements for configurations ``q`` of shape (n, nq), rad."""
        q = np.atleast_2d(q)
        n = q.shape[0]
        R = np.empty((self.njoints, n, 3, 3))
        p = np.empty((self.njoints, n, 3))
        axis = np.zeros((self.njoints, n, 3))
        R[0] = np.eye(3)
        p[0] = 0.0
        for j in range(1, self.njoints):
            a = self.axes[j]
            c = np.cos(q[:, self.idx_q[j], None])
            s = np.sin(q[:, self.idx_q[j], None])
            par = self.parents[j]
            flat = R[par].reshape(3 * n, 3)                           # rows of the parent's rotations
            Rp = (flat @ self.placement_R[j]).reshape(n, 3, 3)        # parent * joint placement
            p[j] = p[par] + (flat @ self.placement_p[j]).reshape(n, 3)
            # times the rotation about local axis a: column a is kept, the other two turn
            i1, i2 = (a + 1) % 3, (a + 2) % 3
            Rj = R[j]
            Rj[:, :, a] = Rp[:, :, a]
            Rj[:, :, i1] = c * Rp[:, :, i1] + s * Rp[:, :, i2]
            Rj[:, :, i2] = c * Rp[:, :, i2] - s * Rp[:, :, i1]
            axis[j] = Rp[:, :, a]
        return Placements(R=R, p=p, axis=axis)

    def frame_placement(self, pl: Placements, joint: int, local: tuple) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (n, 3, 3) and position (n, 3) m of a frame fixed to ``joint`` at
        placement ``local = (R, p)`` in that joint's frame."""
        Rl, pl_ = local
        n = pl.R.shape[1]
        flat = pl.R[joint].reshape(3 * n, 3)
        return (flat @ Rl).reshape(n, 3, 3), pl.p[joint] + (flat @ pl_).reshape(n, 3)

    def frame(self, fid: int) -> tuple[int, tuple]:
        """Parent joint and local placement ``(R, p)`` of the model's frame ``fid``."""
        f = self.model.frames[fid]
        return int(f.parentJoint), (np.array(f.placement.rotation), np.array(f.placement.translation))

    def point_jacobian(self, pl: Placements, joint: int, point: np.ndarray,
                       out: np.ndarray | None = None) -> np.ndarray:
        """Jacobian of a point fixed to ``joint``, world axes (Pinocchio's ``LOCAL_WORLD_ALIGNED``).

        Parameters
        ----------
        pl : Placements
        joint : int
            The joint the point moves with.
        point : ndarray of shape (n, 3)
            m, world position of the point.
        out : ndarray of shape (n, 6, nq), optional
            Written in place (a view into a larger Jacobian, say); every entry is set.

        Returns
        -------
        ndarray of shape (n, 6, nq)
            Rows: linear velocity (m/s per rad/s), then angular velocity, world axes.
        """
        n = point.shape[0]
        if out is None:
            J = np.zeros((n, 6, self.nq))
        else:
            J = out
            J[...] = 0.0
        for j in self.support[joint]:
            col = self.idx_q[j]
            z = pl.axis[j]
            J[:, :3, col] = cross_rows(z, point - pl.p[j])
            J[:, 3:, col] = z
        return J

    def point_drift(self, pl: Placements, joint: int, point: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration of a point at ``q̈ = 0`` (``J̇ q̇``; Pinocchio's classical acceleration).

        Parameters
        ----------
        pl : Placements
        joint : int
        point : ndarray of shape (n, 3)
            m, world.
        v : ndarray of shape (n, nq)
            rad/s.

        Returns
        -------
        ndarray of shape (n, 3)
            m/s^2, world axes.
        """
        return self._point_motion(pl, joint, point, v)[0]

    def _point_motion(self, pl: Placements, joint: int, point: np.ndarray, v: np.ndarray) -> tuple:
        """Of a point fixed to ``joint`` at rates ``v``: its acceleration at ``q̈ = 0`` (m/s^2),
        the body's angular acceleration at ``q̈ = 0`` (rad/s^2), the point's velocity (m/s) and the
        body's angular velocity (rad/s), each (n, 3), world axes."""
        chain = self.support[joint]
        n = point.shape[0]
        omega = np.zeros((n, 3))          # angular velocity of the body before joint j
        # velocity of each joint origin and of the point
        vel_point = np.zeros((n, 3))
        vel_origin = {}
        for pos, j in enumerate(chain):
            o = np.zeros((n, 3))
            for i in chain[:pos]:
                o += cross_rows(pl.axis[i], pl.p[j] - pl.p[i]) * v[:, self.idx_q[i], None]
            vel_origin[j] = o
            vel_point += cross_rows(pl.axis[j], point - pl.p[j]) * v[:, self.idx_q[j], None]
        acc = np.zeros((n, 3))
        alpha = np.zeros((n, 3))
        for j in chain:
            z = pl.axis[j]
            qd = v[:, self.idx_q[j], None]
            zdot = cross_rows(omega, z)
            acc += qd * (cross_rows(zdot, point - pl.p[j]) + cross_rows(z, vel_point - vel_origin[j]))
            alpha += qd * zdot
            omega = omega + z * qd
        return acc, alpha, vel_point, omega

    # ------------------------------------------------------------------ closure

    def closure(self, pl: Placements, jacobian: bool = True, residual: bool = True):
        """Closure residual ``-log6(c1Mc2)`` (n, 6) and Jacobian (n, 6, nq) of the grasp's weld.

        The same numbers as Pinocchio's ``RigidConstraintModel.calc`` followed by
        ``-log6(cdata.c1Mc2)`` and ``RigidConstraintModel.jacobian`` (frame of the first
        joint's contact placement, ``LOCAL``). ``jacobian=False`` (resp. ``residual=False``)
        skips the Jacobian (resp. the residual) and returns ``None`` in its place.
        """
        R1, p1 = self.frame_placement(pl, self.j1, self.c1)
        R1t = np.swapaxes(R1, 1, 2)
        phi = None
        if residual:
            R2, p2 = self.frame_placement(pl, self.j2, self.c2)
            phi = -closure_residual(R1t @ R2, np.einsum("nji,nj->ni", R1, p2 - p1))
        if not jacobian:
            return phi, None
        # J = Ad(c1Mo) (J_joint1 - J_joint2), both taken at the point c1
        Jw = self.point_jacobian(pl, self.j1, p1)
        for j in self.support[self.j2]:              # minus joint 2's columns, in place
            col = self.idx_q[j]
            z = pl.axis[j]
            Jw[:, :3, col] -= cross_rows(z, p1 - pl.p[j])
            Jw[:, 3:, col] -= z
        J = np.empty_like(Jw)
        J[:, :3] = R1t @ Jw[:, :3]
        J[:, 3:] = R1t @ Jw[:, 3:]
        return phi, J


    def closure_drift(self, pl: Placements, v: np.ndarray) -> np.ndarray:
        """``J̇ q̇`` of the closure (n, 6): the derivative of ``J q̇`` at ``q̈ = 0`` along the motion,
        ``J`` the Jacobian of :meth:`closure`; along a motion that keeps the closure
        ``J q̈ = -J̇ q̇``.

        With ``J q̇ = Ad(c1Mo) u``, ``u = [v1(c1) - v2(c1), ω1 - ω2]`` the velocity of the
        point c1 on body 1 less that of the point of body 2 where c1 is, and the angular
        velocities (world axes): ``J̇ q̇ = R1^T (u̇ - ω1 × u)`` per half, ``u̇`` from the two
        bodies' accelerations at ``q̈ = 0`` (:meth:`point_drift`), less ``ω2 × (v1 - v2)`` for
        the point c1 moving on body 2 with body 1's velocity. Exact, where a central
        difference of ``J`` carries about 1e-10 of round-off.

        Parameters
        ----------
        pl : Placements
            At the configurations ``q``.
        v : ndarray of shape (n, nq)
            rad/s.

        Returns
        -------
        ndarray of shape (n, 6)
            m/s^2 and rad/s^2, in the frame of the first joint's contact placement (``LOCAL``).
        """
        R1, p1 = self.frame_placement(pl, self.j1, self.c1)
        acc1, alpha1, vel1, om1 = self._point_motion(pl, self.j1, p1, v)
        acc2, alpha2, vel2, om2 = self._point_motion(pl, self.j2, p1, v)
        u_lin, u_ang = vel1 - vel2, om1 - om2
        du_lin = acc1 - acc2 - cross_rows(om2, u_lin)
        du_ang = alpha1 - alpha2
        out = np.empty((p1.shape[0], 6))
        out[:, :3] = np.einsum("nji,nj->ni", R1, du_lin - cross_rows(om1, u_lin))
        out[:, 3:] = np.einsum("nji,nj->ni", R1, du_ang - cross_rows(om1, u_ang))
        return out


def batch_kinematics(mechanism: Mechanism) -> BatchKinematics:
    """The :class:`BatchKinematics` of a mechanism (its frames as they are now).

    Parameters
    ----------
    mechanism : Mechanism

    Returns
    -------
    BatchKinematics
    """
    return BatchKinematics(mechanism)


def closure_residuals(mechanism: Mechanism, q: np.ndarray) -> np.ndarray:
    """Closure residual of the grasp at many configurations, :meth:`Mechanism.closure_residual` of each.

    Parameters
    ----------
    mechanism : Mechanism
    q : ndarray of shape (n, nq)
        rad.

    Returns
    -------
    ndarray of shape (n, 6)
        ``-log6(c1Mc2)`` per configuration: translation (m), rotation (rad). All at once by
        :class:`BatchKinematics`; sample by sample with Pinocchio for an arm model whose joints
        it does not support.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    try:
        bk = BatchKinematics(mechanism)
    except ConfigurationError:
        data = mechanism.model.createData()
        cdata = mechanism.constraint.createData()
        return np.array([mechanism.closure_residual(qi, data, cdata) for qi in q]).reshape(-1, 6)
    return bk.closure(bk.placements(q), jacobian=False)[0]
