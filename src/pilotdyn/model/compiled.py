"""Compiled (numba) closed-chain dynamics and the virtual experiment's integration loop.

:func:`pilotdyn.simulation.experiment.simulate` integrates about 24 000 constrained
forward-dynamics evaluations for a 30 s record. Through Pinocchio's Python bindings each
``constraintDynamics`` call costs about 7.5 µs CPU on the project's machine, most of it the
call's own overhead: 0.18 s for the evaluations alone, more than the 0.15 s wanted for the
whole simulation (``docs/performance.md``). This module computes the same quantities with ``numba``-compiled loops over
plain arrays extracted once from the mechanism's Pinocchio model, and runs the whole
Runge-Kutta loop (stages, closure restore, divergence checks) in compiled code.

What it supports: a kinematic tree of 1-DOF revolute joints about a local axis (Pinocchio's
``RX``, ``RY``, ``RZ``: pilotdyn's mechanism and the .osim arms of
:mod:`pilotdyn.model.osim_arm`), one 6D weld (``CONTACT_6D``) expressed in the ``LOCAL`` frame
with its Baumgarte gains, and the linear joint laws ``m = m0 + k q + r q̇`` (``tau = -m``) on
the first coordinates. :func:`compiled_model` says why a mechanism is not supported;
``simulate`` then keeps Pinocchio's path.

The algorithms are those of Pinocchio's ``constraintDynamics`` (``constrained-dynamics.hxx`` of
Pinocchio 4.1; CRBA and RNEA as in Featherstone 2008, ``docs/references.md``), all spatial quantities in the world (seat) frame at its origin, vectors
ordered ``[linear, angular]``:

* forward pass: joint placements ``oMi = oMparent · jointPlacement · R_axis(q_i)``, motion
  subspaces ``S_i = [p_i × z_i, z_i]``, velocities ``v_i = v_parent + S_i q̇_i``, bias
  accelerations ``a_i = a_parent + v_parent × S_i q̇_i`` (the ``q̈ = 0`` part);
* backward pass: ``f_i = I_i (a_i - g) + v_i ×* I_i v_i`` accumulated to the root gives the bias
  ``b = C(q, q̇) q̇ + G(q)`` (RNEA, ``g`` the total gravity ``g - a_seat`` of the seat frame);
  composite inertias give the joint-space inertia ``M`` (CRBA), plus the armature;
* the weld (frames ``c1`` on joint 1 and ``c2`` on joint 2): residual ``r = -log6(c1Mc2)``,
  Jacobian ``J = Ad(c1Mo) (J_1 - J_2)`` (``LOCAL``, the frame of ``c1``), the constraint's
  right-hand side ``J q̈ = -Ad(c1Mo)(a_1 - a_2) - (J q̇) × (Ad(c1Mo) v_2) - Kp r - Kd J q̇``
  (drift ``J̇ q̇`` and Baumgarte terms, as Pinocchio forms them);
* KKT system ``[M Jᵀ; J 0] [q̈; -λ] = [τ - b; rhs]`` solved by the Schur complement: Cholesky
  ``M = L Lᵀ``, ``W = L⁻¹ Jᵀ``, Cholesky of the Delassus matrix ``Wᵀ W = J M⁻¹ Jᵀ``. Pinocchio
  solves the same system by a proximal iteration (``mu = 1e-10``, 3 iterations, the settings
  of :class:`pilotdyn.model.dynamics.Dynamics`); the two agree to round-off
  (``tests/test_model_compiled.py``).

The closure restore after each output sample is :meth:`Mechanism.restore_step`'s: one
minimum-norm Gauss-Newton step ``q -= Jᵀ (J Jᵀ)⁻¹ r`` on the 6 closure equations (the paper's
Eq. 7 with an isotropic ``K``, the Moore-Penrose pseudo-inverse), the velocity
made tangent with the Jacobian at the new ``q`` (``v -= Jᵀ (J Jᵀ)⁻¹ J v``), and Gauss-Newton to
the tolerance when the residual exceeds ``fallback``.

Compiled functions are cached on disk (``numba``'s ``cache=True``: next to this file, or in
``NUMBA_CACHE_DIR``, or numba's user-wide cache directory); when none of them is writable they
are compiled in each process instead (about 20 s of CPU, ``docs/performance.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import ConfigurationError, SimulationError
from .laws import JointLaw
from .mechanism import Mechanism

__all__ = ["CompiledModel", "compiled_model", "unsupported_reason", "choose_engine", "constrained_acceleration",
           "closure", "restore_step", "integrate", "workspace", "joint_placements", "frame_placement",
           "log6", "weld_closure", "jit", "STATUS_OK", "STATUS_DIVERGED",
           "STATUS_NOT_RESTORED", "STATUS_SINGULAR"]

#: Status codes of :func:`integrate` (and of the compiled kernels).
STATUS_OK, STATUS_DIVERGED, STATUS_NOT_RESTORED, STATUS_SINGULAR = 0, 1, 2, 3

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def jit(function):
    """``numba.njit(cache=True)``, or without the disk cache when no cache directory is writable.

    Parameters
    ----------
    function : callable
        A function numba can compile in ``nopython`` mode.

    Returns
    -------
    numba dispatcher
    """
    import numba

    try:
        return numba.njit(cache=True)(function)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return numba.njit(function)


@dataclass(frozen=True)
class CompiledModel:
    """A mechanism as the plain arrays of the compiled kernels (extracted once).

    Attributes
    ----------
    parents : ndarray of shape (njoints,), int64
        Parent joint of each joint (index 0: the universe, its own parent).
    axes : ndarray of shape (njoints,), int64
        Local rotation axis of each joint: 0, 1, 2 for x, y, z (-1 for the universe).
    idx_v : ndarray of shape (njoints,), int64
        Coordinate index of each joint (``idx_q == idx_v`` for revolute joints; -1 for the universe).
    placement_R, placement_p : ndarray of shape (njoints, 3, 3), (njoints, 3)
        Joint placement in the parent joint's frame (Pinocchio's ``jointPlacements``): rotation
        and translation (m).
    mass : ndarray of shape (njoints,)
        kg, the body carried by each joint (Pinocchio's ``inertias``; zero for the universe).
    lever : ndarray of shape (njoints, 3)
        m, its centre of mass in the joint frame.
    inertia : ndarray of shape (njoints, 3, 3)
        kg m^2, its rotational inertia about the centre of mass, joint frame.
    armature : ndarray of shape (nv,)
        kg m^2, added to the diagonal of ``M``.
    weld_joints : ndarray of shape (2,), int64
        Joints of the weld's two frames ``c1``, ``c2`` (Pinocchio's ``joint1_id``, ``joint2_id``).
    weld_R, weld_p : ndarray of shape (2, 3, 3), (2, 3)
        Placements of ``c1`` and ``c2`` in their joints' frames (``joint1_placement``,
        ``joint2_placement``): rotation and translation (m).
    baumgarte : ndarray of shape (2,)
        Gains ``Kp`` (1/s^2) and ``Kd`` (1/s) of the weld's Baumgarte corrector.
    """

    parents: np.ndarray
    axes: np.ndarray
    idx_v: np.ndarray
    placement_R: np.ndarray
    placement_p: np.ndarray
    mass: np.ndarray
    lever: np.ndarray
    inertia: np.ndarray
    armature: np.ndarray
    weld_joints: np.ndarray
    weld_R: np.ndarray
    weld_p: np.ndarray
    baumgarte: np.ndarray

    @property
    def nv(self) -> int:
        return int(self.armature.shape[0])

    def arrays(self) -> tuple:
        """The attributes in the order of the compiled kernels' first arguments."""
        return (self.parents, self.axes, self.idx_v, self.placement_R, self.placement_p, self.mass,
                self.lever, self.inertia, self.armature, self.weld_joints, self.weld_R, self.weld_p,
                self.baumgarte)


def unsupported_reason(mechanism: Mechanism) -> str | None:
    """Why the compiled kernels cannot run a mechanism, or None when they can.

    Parameters
    ----------
    mechanism : Mechanism

    Returns
    -------
    str or None
        One sentence naming the first unsupported joint or constraint.
    """
    model = mechanism.model
    for j in range(1, model.njoints):
        kind = model.joints[j].shortname()
        if kind not in _AXES:
            return f"joint {model.names[j]!r} is a {kind}, not a revolute joint about a local axis"
    if model.nq != model.nv:
        return "the configuration and velocity spaces differ"
    c = mechanism.constraint
    if c.type != pin.ContactType.CONTACT_6D:
        return "the closure is not a 6D weld"
    if c.reference_frame != pin.ReferenceFrame.LOCAL:
        return "the weld is not expressed in the LOCAL frame"
    return None


def choose_engine(mechanism: Mechanism, engine: str, fallback: str, error: type, task: str,
                  reason: str | None = None) -> str:
    """The engine that runs a stage: ``'compiled'`` when the kernels can, else ``fallback``.

    The one rule of ``simulate``'s and ``reconstruct``'s ``engine`` argument: ``'auto'`` takes
    the kernels whenever :func:`unsupported_reason` (and the caller's own ``reason``) allows,
    ``'compiled'`` insists on them, ``fallback`` (the stage's NumPy or Pinocchio path) avoids them.

    Parameters
    ----------
    mechanism : Mechanism
    engine : {'auto', 'compiled', fallback}
        What the caller asked for.
    fallback : str
        The stage's other engine's name (``'pinocchio'``, ``'numpy'``).
    error : type
        The stage's exception class, raised for an unknown ``engine`` or an impossible
        ``'compiled'``.
    task : str
        What the stage does, for the message ("run this simulation").
    reason : str, optional
        Why the kernels cannot run this call beyond the mechanism (e.g. a nonlinear law).

    Returns
    -------
    str
        ``'compiled'`` or ``fallback``.
    """
    if engine not in ("auto", "compiled", fallback):
        raise error(f"engine must be 'auto', 'compiled' or '{fallback}', got {engine!r}")
    if engine == fallback:
        return engine
    reason = unsupported_reason(mechanism) or reason
    if reason is None:
        return "compiled"
    if engine == "compiled":
        raise error(f"engine 'compiled' cannot {task}: {reason}")
    return fallback


def compiled_model(mechanism: Mechanism) -> CompiledModel:
    """The plain arrays of a mechanism for the compiled kernels.

    Parameters
    ----------
    mechanism : Mechanism
        Revolute joints about local axes and one 6D ``LOCAL`` weld (:func:`unsupported_reason`).

    Returns
    -------
    CompiledModel

    Raises
    ------
    ConfigurationError
        If the mechanism is not supported (the message says why).
    """
    reason = unsupported_reason(mechanism)
    if reason is not None:
        raise ConfigurationError(f"the compiled dynamics cannot run this arm model: {reason}")
    model, c = mechanism.model, mechanism.constraint
    nj = model.njoints
    axes = np.full(nj, -1, dtype=np.int64)
    idx_v = np.full(nj, -1, dtype=np.int64)
    for j in range(1, nj):
        axes[j] = _AXES[model.joints[j].shortname()]
        idx_v[j] = model.joints[j].idx_v
    gains = c.m_baumgarte_parameters

    def frozen(a, dtype=float):
        a = np.ascontiguousarray(np.array(a, dtype=dtype))
        a.setflags(write=False)
        return a

    return CompiledModel(
        parents=frozen([model.parents[j] for j in range(nj)], np.int64),
        axes=frozen(axes, np.int64), idx_v=frozen(idx_v, np.int64),
        placement_R=frozen([model.jointPlacements[j].rotation for j in range(nj)]),
        placement_p=frozen([model.jointPlacements[j].translation for j in range(nj)]),
        mass=frozen([model.inertias[j].mass for j in range(nj)]),
        lever=frozen([model.inertias[j].lever for j in range(nj)]),
        inertia=frozen([model.inertias[j].inertia for j in range(nj)]),
        armature=frozen(model.armature),
        weld_joints=frozen([c.joint1_id, c.joint2_id], np.int64),
        weld_R=frozen([c.joint1_placement.rotation, c.joint2_placement.rotation]),
        weld_p=frozen([c.joint1_placement.translation, c.joint2_placement.translation]),
        baumgarte=frozen([gains.Kp, gains.Kd]))


# ---------------------------------------------------------------------------------------------
# compiled kernels (plain loops on small arrays; the Python wrappers are further down). Nothing
# is allocated per evaluation: every kernel works in a workspace made once by _workspace.


@jit
def workspace(nj, nv):
    """Scratch arrays of the compiled kernels (a numba kernel, callable from other compiled code).

    Parameters
    ----------
    nj, nv : int
        Joints (universe included) and coordinates of the :class:`CompiledModel`.

    Returns
    -------
    tuple of ndarray
        In the order the kernels unpack them: ``R`` (nj, 3, 3) and ``p`` (nj, 3), the joint
        placements of :func:`joint_placements`; ``S`` (nj, 6), the motion subspaces; then the
        dynamics' scratch (``mc``, ``Io``, ``vel``, ``acc``, ``f``, composite inertias, ``M``, ``b``,
        ``u``), ``J``, ``Jw``, ``W`` (6, nv), ``D`` (6, 6), ``six`` (12, 6), ``m33`` (6, 3, 3),
        ``v3`` (6, 3).
    """
    return (np.zeros((nj, 3, 3)), np.zeros((nj, 3)), np.zeros((nj, 6)),        # R, p, S
            np.zeros((nj, 3)), np.zeros((nj, 3, 3)),                          # mc, Io
            np.zeros((nj, 6)), np.zeros((nj, 6)), np.zeros((nj, 6)),          # vel, acc, f
            np.zeros(nj), np.zeros((nj, 3)), np.zeros((nj, 3, 3)),            # composite mass, mc, Io
            np.zeros((nv, nv)), np.zeros(nv), np.zeros(nv),                   # M, b, u
            np.zeros((6, nv)), np.zeros((6, nv)), np.zeros((6, nv)),          # J, Jw, W
            np.zeros((6, 6)), np.zeros((12, 6)), np.zeros((6, 3, 3)), np.zeros((6, 3)))  # D, six, m33, v3


@jit
def joint_placements(q, parents, axes, idx_v, placement_R, placement_p, R, p, Rp):
    """World placements of every joint frame at ``q`` (Pinocchio's ``oMi``), a numba kernel.

    Parameters
    ----------
    q : ndarray of shape (nv,)
        rad.
    parents, axes, idx_v, placement_R, placement_p : ndarray
        The :class:`CompiledModel`'s arrays of those names.
    R, p : ndarray of shape (nj, 3, 3), (nj, 3)
        Written: rotation (joint to world) and origin (m, world) of each joint frame.
    Rp : ndarray of shape (3, 3)
        Scratch.
    """
    R[0, :, :] = 0.0
    R[0, 0, 0] = R[0, 1, 1] = R[0, 2, 2] = 1.0
    p[0, :] = 0.0
    for j in range(1, parents.shape[0]):
        par = parents[j]
        # parent placement times the joint placement
        for a in range(3):
            p[j, a] = p[par, a] + (R[par, a, 0] * placement_p[j, 0] + R[par, a, 1] * placement_p[j, 1]
                                   + R[par, a, 2] * placement_p[j, 2])
            for b in range(3):
                Rp[a, b] = (R[par, a, 0] * placement_R[j, 0, b] + R[par, a, 1] * placement_R[j, 1, b]
                            + R[par, a, 2] * placement_R[j, 2, b])
        # times the rotation about the local axis k: column k kept, the other two turn
        k = axes[j]
        i1 = (k + 1) % 3
        i2 = (k + 2) % 3
        c = math.cos(q[idx_v[j]])
        s = math.sin(q[idx_v[j]])
        for a in range(3):
            R[j, a, k] = Rp[a, k]
            R[j, a, i1] = c * Rp[a, i1] + s * Rp[a, i2]
            R[j, a, i2] = c * Rp[a, i2] - s * Rp[a, i1]


@jit
def _motion_subspaces(R, p, axes, S):
    """World motion subspace ``S[j] = [p_j × z_j, z_j]`` of every joint (column of ``J``)."""
    for j in range(1, axes.shape[0]):
        k = axes[j]
        z0, z1, z2 = R[j, 0, k], R[j, 1, k], R[j, 2, k]
        S[j, 0] = p[j, 1] * z2 - p[j, 2] * z1
        S[j, 1] = p[j, 2] * z0 - p[j, 0] * z2
        S[j, 2] = p[j, 0] * z1 - p[j, 1] * z0
        S[j, 3] = z0
        S[j, 4] = z1
        S[j, 5] = z2


@jit
def frame_placement(R, p, joint, local_R, local_p, out_R, out_p):
    """World placement of a frame fixed to a joint, a numba kernel.

    Parameters
    ----------
    R, p : ndarray of shape (nj, 3, 3), (nj, 3)
        Joint placements (:func:`joint_placements`).
    joint : int
        The joint the frame moves with.
    local_R, local_p : ndarray of shape (3, 3), (3,)
        The frame's placement in that joint's frame (rotation, translation in m).
    out_R, out_p : ndarray of shape (3, 3), (3,)
        Written: the frame's rotation (frame to world) and origin (m, world).
    """
    for a in range(3):
        out_p[a] = p[joint, a] + R[joint, a, 0] * local_p[0] + R[joint, a, 1] * local_p[1] \
            + R[joint, a, 2] * local_p[2]
        for b in range(3):
            out_R[a, b] = R[joint, a, 0] * local_R[0, b] + R[joint, a, 1] * local_R[1, b] \
                + R[joint, a, 2] * local_R[2, b]


@jit
def log6(R, t, out):
    """``log6`` of a rigid transform (Pinocchio's ``log6``), a numba kernel.

    ``ω = log3(R)``, ``v = α t - ω × t / 2 + β (ω·t) ω``; with ``t = 0`` the angular half is
    ``log3(R)`` alone.

    Parameters
    ----------
    R : ndarray of shape (3, 3)
        Rotation (angle below π).
    t : ndarray of shape (3,)
        m, translation.
    out : ndarray of shape (6,)
        Written: ``[v (m), ω (rad)]``.
    """
    s0 = 0.5 * (R[2, 1] - R[1, 2])                    # sin(θ) u
    s1 = 0.5 * (R[0, 2] - R[2, 0])
    s2 = 0.5 * (R[1, 0] - R[0, 1])
    sin_t = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    cos_t = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    theta = math.atan2(sin_t, cos_t)
    t2 = theta * theta
    if theta < 1e-4:
        factor = 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0    # θ / sin θ
    else:
        factor = theta / sin_t
    w0, w1, w2 = factor * s0, factor * s1, factor * s2
    if theta < 1e-3:
        alpha = 1.0 - t2 / 12.0 - t2 * t2 / 720.0
        beta = 1.0 / 12.0 + t2 / 720.0
    else:
        st, ct = math.sin(theta), math.cos(theta)
        alpha = theta * st / (2.0 * (1.0 - ct))
        beta = 1.0 / t2 - st / (2.0 * theta * (1.0 - ct))
    wt = beta * (w0 * t[0] + w1 * t[1] + w2 * t[2])
    out[0] = alpha * t[0] - 0.5 * (w1 * t[2] - w2 * t[1]) + wt * w0
    out[1] = alpha * t[1] - 0.5 * (w2 * t[0] - w0 * t[2]) + wt * w1
    out[2] = alpha * t[2] - 0.5 * (w0 * t[1] - w1 * t[0]) + wt * w2
    out[3] = w0
    out[4] = w1
    out[5] = w2


@jit
def _weld(R, p, S, parents, idx_v, weld_joints, weld_R, weld_p, r, J, Jw, m33, v3):
    """The weld at the placements ``R``, ``p``: residual ``r = -log6(c1Mc2)`` (6,) and Jacobian ``J``
    (6, nv) ``= Ad(c1Mo) (J_1 - J_2)`` (``LOCAL``); ``c1``'s world placement is left in
    ``m33[0]``, ``v3[0]`` (``Jw``, the rest of ``m33``, ``v3``: scratch)."""
    Rc1, pc1, Rc2, pc2, R12, p12 = m33[0], v3[0], m33[1], v3[1], m33[2], v3[2]
    frame_placement(R, p, weld_joints[0], weld_R[0], weld_p[0], Rc1, pc1)
    frame_placement(R, p, weld_joints[1], weld_R[1], weld_p[1], Rc2, pc2)
    # c1Mc2 = c1Mo oMc2
    for a in range(3):
        p12[a] = Rc1[0, a] * (pc2[0] - pc1[0]) + Rc1[1, a] * (pc2[1] - pc1[1]) + Rc1[2, a] * (pc2[2] - pc1[2])
        for b in range(3):
            R12[a, b] = Rc1[0, a] * Rc2[0, b] + Rc1[1, a] * Rc2[1, b] + Rc1[2, a] * Rc2[2, b]
    log6(R12, p12, r)
    for i in range(6):
        r[i] = -r[i]
    # J: the world columns of joint 1's support minus joint 2's, then expressed in c1
    Jw[:, :] = 0.0
    for side in range(2):
        sign = 1.0 if side == 0 else -1.0
        j = weld_joints[side]
        while j > 0:
            col = idx_v[j]
            for i in range(6):
                Jw[i, col] += sign * S[j, i]
            j = parents[j]
    for col in range(J.shape[1]):
        # Ad(c1Mo) [v; w] = [Rc1ᵀ (v + w × pc1), Rc1ᵀ w]
        x0 = Jw[0, col] + Jw[4, col] * pc1[2] - Jw[5, col] * pc1[1]
        x1 = Jw[1, col] + Jw[5, col] * pc1[0] - Jw[3, col] * pc1[2]
        x2 = Jw[2, col] + Jw[3, col] * pc1[1] - Jw[4, col] * pc1[0]
        for a in range(3):
            J[a, col] = Rc1[0, a] * x0 + Rc1[1, a] * x1 + Rc1[2, a] * x2
            J[3 + a, col] = Rc1[0, a] * Jw[3, col] + Rc1[1, a] * Jw[4, col] + Rc1[2, a] * Jw[5, col]


@jit
def _to_c1(Rc1, pc1, m, out):
    """``out = Ad(c1Mo) m``: a world motion ``m = [v, ω]`` (at the origin) expressed in ``c1``."""
    x0 = m[0] + m[4] * pc1[2] - m[5] * pc1[1]
    x1 = m[1] + m[5] * pc1[0] - m[3] * pc1[2]
    x2 = m[2] + m[3] * pc1[1] - m[4] * pc1[0]
    for a in range(3):
        out[a] = Rc1[0, a] * x0 + Rc1[1, a] * x1 + Rc1[2, a] * x2
        out[3 + a] = Rc1[0, a] * m[3] + Rc1[1, a] * m[4] + Rc1[2, a] * m[5]


@jit
def _cholesky(A, n):
    """In-place lower Cholesky factor of the leading ``n × n`` block of ``A``; False if not
    positive definite."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


@jit
def _forward_substitution(L, b, n):
    """``b = L⁻¹ b`` in place (``L`` lower triangular, leading ``n × n`` block)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]


@jit
def _back_substitution(L, b, n):
    """``b = L⁻ᵀ b`` in place."""
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@jit
def _min_norm(J, b, out, G, y):
    """Minimum-norm solution ``out = Jᵀ (J Jᵀ)⁻¹ b`` of ``J x = b`` (full row rank); False if
    singular. ``G`` (6, 6) and ``y`` (6,) are scratch."""
    m, n = J.shape
    for i in range(m):
        for k in range(i + 1):
            s = 0.0
            for c in range(n):
                s += J[i, c] * J[k, c]
            G[i, k] = s
        y[i] = b[i]
    if not _cholesky(G, m):
        return False
    _forward_substitution(G, y, m)
    _back_substitution(G, y, m)
    for c in range(n):
        s = 0.0
        for i in range(m):
            s += J[i, c] * y[i]
        out[c] = s
    return True


@jit
def _inertia_action(mass, mc, Io, m, out):
    """``out = I m`` for a world spatial inertia (mass, first moment ``mc``, rotational inertia
    ``Io`` about the origin) and a motion ``m = [v, ω]``: ``[mass v + ω × mc, mc × v + Io ω]``."""
    out[0] = mass * m[0] + m[4] * mc[2] - m[5] * mc[1]
    out[1] = mass * m[1] + m[5] * mc[0] - m[3] * mc[2]
    out[2] = mass * m[2] + m[3] * mc[1] - m[4] * mc[0]
    for a in range(3):
        out[3 + a] = Io[a, 0] * m[3] + Io[a, 1] * m[4] + Io[a, 2] * m[5]
    out[3] += mc[1] * m[2] - mc[2] * m[1]
    out[4] += mc[2] * m[0] - mc[0] * m[2]
    out[5] += mc[0] * m[1] - mc[1] * m[0]


@jit
def _motion_cross(a, b, out):
    """``out = a × b`` of two motions ``[v, ω]`` (spatial cross product)."""
    out[0] = a[4] * b[2] - a[5] * b[1] + a[1] * b[5] - a[2] * b[4]
    out[1] = a[5] * b[0] - a[3] * b[2] + a[2] * b[3] - a[0] * b[5]
    out[2] = a[3] * b[1] - a[4] * b[0] + a[0] * b[4] - a[1] * b[3]
    out[3] = a[4] * b[5] - a[5] * b[4]
    out[4] = a[5] * b[3] - a[3] * b[5]
    out[5] = a[3] * b[4] - a[4] * b[3]


@jit
def _constrained_acceleration(q, v, tau, gravity, parents, axes, idx_v, placement_R, placement_p,
                              mass, lever, inertia, armature, weld_joints, weld_R, weld_p, baumgarte,
                              ws, out):
    """``out = q̈``, constrained forward dynamics (module docstring) in the workspace ``ws``; False
    if ``M`` or the Delassus matrix is not positive definite."""
    (R, p, S, mc, Io, vel, acc, f, cmass, cmc, cIo, M, b, u, J, Jw, W, D, six, m33, v3) = ws
    nj = parents.shape[0]
    nv = armature.shape[0]
    joint_placements(q, parents, axes, idx_v, placement_R, placement_p, R, p, m33[0])
    _motion_subspaces(R, p, axes, S)
    # world spatial inertias: mass, first moment m c, rotational inertia about the origin
    c, Ic, tmp = v3[0], m33[0], m33[1]
    for j in range(1, nj):
        m = mass[j]
        for a in range(3):
            c[a] = p[j, a] + R[j, a, 0] * lever[j, 0] + R[j, a, 1] * lever[j, 1] + R[j, a, 2] * lever[j, 2]
            mc[j, a] = m * c[a]
            for bb in range(3):
                tmp[a, bb] = R[j, a, 0] * inertia[j, 0, bb] + R[j, a, 1] * inertia[j, 1, bb] \
                    + R[j, a, 2] * inertia[j, 2, bb]
        for a in range(3):
            for bb in range(3):
                Ic[a, bb] = tmp[a, 0] * R[j, bb, 0] + tmp[a, 1] * R[j, bb, 1] + tmp[a, 2] * R[j, bb, 2]
        cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        for a in range(3):
            for bb in range(3):
                Io[j, a, bb] = Ic[a, bb] - m * c[a] * c[bb]
            Io[j, a, a] += m * cc
    # forward pass: velocities and bias accelerations (q̈ = 0), world frame
    vel[0, :] = 0.0
    acc[0, :] = 0.0
    sq = six[0]
    cr = six[1]
    for j in range(1, nj):
        par = parents[j]
        qd = v[idx_v[j]]
        for i in range(6):
            sq[i] = S[j, i] * qd
        # a_j = a_parent + v_parent × (S_j q̇_j), v_j = v_parent + S_j q̇_j
        _motion_cross(vel[par], sq, cr)
        for i in range(6):
            acc[j, i] = acc[par, i] + cr[i]
            vel[j, i] = vel[par, i] + sq[i]
    # body forces f_j = I_j (a_j - g) + v_j ×* (I_j v_j) (Newton-Euler)
    h, ag = six[0], six[1]
    for j in range(1, nj):
        for i in range(6):
            ag[i] = acc[j, i]
        ag[0] -= gravity[0]
        ag[1] -= gravity[1]
        ag[2] -= gravity[2]
        _inertia_action(mass[j], mc[j], Io[j], ag, f[j])
        _inertia_action(mass[j], mc[j], Io[j], vel[j], h)
        w0, w1, w2 = vel[j, 3], vel[j, 4], vel[j, 5]
        l0, l1, l2 = vel[j, 0], vel[j, 1], vel[j, 2]
        f[j, 0] += w1 * h[2] - w2 * h[1]
        f[j, 1] += w2 * h[0] - w0 * h[2]
        f[j, 2] += w0 * h[1] - w1 * h[0]
        f[j, 3] += w1 * h[5] - w2 * h[4] + l1 * h[2] - l2 * h[1]
        f[j, 4] += w2 * h[3] - w0 * h[5] + l2 * h[0] - l0 * h[2]
        f[j, 5] += w0 * h[4] - w1 * h[3] + l0 * h[1] - l1 * h[0]
    # backward pass: bias b (RNEA) and M (CRBA, composite inertias), armature on the diagonal
    for j in range(nj):
        cmass[j] = mass[j]
        for a in range(3):
            cmc[j, a] = mc[j, a]
            for bb in range(3):
                cIo[j, a, bb] = Io[j, a, bb]
    F = six[2]
    for j in range(nj - 1, 0, -1):
        par = parents[j]
        col = idx_v[j]
        s = 0.0
        for i in range(6):
            s += S[j, i] * f[j, i]
        b[col] = s
        _inertia_action(cmass[j], cmc[j], cIo[j], S[j], F)
        k = j
        while k > 0:
            s = 0.0
            for i in range(6):
                s += S[k, i] * F[i]
            M[idx_v[k], col] = s
            M[col, idx_v[k]] = s
            k = parents[k]
        if par > 0:
            for i in range(6):
                f[par, i] += f[j, i]
            cmass[par] += cmass[j]
            for a in range(3):
                cmc[par, a] += cmc[j, a]
                for bb in range(3):
                    cIo[par, a, bb] += cIo[j, a, bb]
    for i in range(nv):
        M[i, i] += armature[i]
    # the weld: residual, Jacobian (c1's placement left in m33[0], v3[0]), velocity error J q̇
    r, ve, da, da_c, v2_c, cr, rhs, mu = six[3], six[4], six[5], six[6], six[7], six[8], six[9], six[10]
    _weld(R, p, S, parents, idx_v, weld_joints, weld_R, weld_p, r, J, Jw, m33, v3)
    Rc1, pc1 = m33[0], v3[0]
    for i in range(6):
        s = 0.0
        for col in range(nv):
            s += J[i, col] * v[col]
        ve[i] = s
    # the drift, as Pinocchio forms it for a LOCAL 6D weld: Ad(c1Mo) of a_1 - a_2 and of v_2
    j1, j2 = weld_joints[0], weld_joints[1]
    for i in range(6):
        da[i] = acc[j1, i] - acc[j2, i]
    _to_c1(Rc1, pc1, da, da_c)
    _to_c1(Rc1, pc1, vel[j2], v2_c)
    _motion_cross(ve, v2_c, cr)
    # rhs = -(Ad a_1 + ve × Ad v_2) + Ad a_2 - Kp r - Kd ve  (Baumgarte terms when the gains are set)
    kp, kd = baumgarte[0], baumgarte[1]
    for i in range(6):
        rhs[i] = -(da_c[i] + cr[i])
        if kp != 0.0 or kd != 0.0:
            rhs[i] += -kp * r[i] - kd * ve[i]
    # KKT by the Schur complement: M = L Lᵀ, W = L⁻¹ Jᵀ, D = Wᵀ W = J M⁻¹ Jᵀ
    if not _cholesky(M, nv):
        return False
    for i in range(6):                                 # row i of W: L⁻¹ (row i of J)
        for col in range(nv):
            W[i, col] = J[i, col]
        _forward_substitution(M, W[i], nv)
    for col in range(nv):
        u[col] = tau[col] - b[col]
    _forward_substitution(M, u, nv)                    # u = L⁻¹ (τ - b)
    for i in range(6):
        s = 0.0
        for col in range(nv):
            s += W[i, col] * u[col]
        mu[i] = s - rhs[i]                             # J M⁻¹ (τ - b) - rhs
        for k in range(i + 1):
            s = 0.0
            for col in range(nv):
                s += W[i, col] * W[k, col]
            D[i, k] = s
    if not _cholesky(D, 6):
        return False
    _forward_substitution(D, mu, 6)
    _back_substitution(D, mu, 6)
    # q̈ = L⁻ᵀ (u - Wᵀ μ)
    for col in range(nv):
        s = u[col]
        for i in range(6):
            s -= W[i, col] * mu[i]
        out[col] = s
    _back_substitution(M, out, nv)
    return True


@jit
def weld_closure(q, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p, ws, r, J):
    """Closure residual and Jacobian of the weld at ``q`` (one kinematic pass), a numba kernel.

    Parameters
    ----------
    q : ndarray of shape (nv,)
        rad.
    parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p : ndarray
        The :class:`CompiledModel`'s arrays of those names.
    ws : tuple
        :func:`workspace`; its joint placements ``ws[0]``, ``ws[1]`` and motion subspaces
        ``ws[2]`` are left at ``q``.
    r : ndarray of shape (6,)
        Written: ``-log6(c1Mc2)``, translation (m) then rotation (rad).
    J : ndarray of shape (6, nv)
        Written: its Jacobian in the frame of ``c1`` (``LOCAL``).
    """
    R, p, S, Jw, m33, v3 = ws[0], ws[1], ws[2], ws[15], ws[19], ws[20]
    joint_placements(q, parents, axes, idx_v, placement_R, placement_p, R, p, m33[0])
    _motion_subspaces(R, p, axes, S)
    _weld(R, p, S, parents, idx_v, weld_joints, weld_R, weld_p, r, J, Jw, m33, v3)


@jit
def _restore_step(q, v, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p,
                  tol, fallback, max_iter, ws, r_before, r_after):
    """:meth:`Mechanism.restore_step` in place on ``q``, ``v``; returns a status code. The residual
    before is left in ``r_before``, the one at the restored ``q`` in ``r_after``."""
    nv = q.shape[0]
    J, dq, D, six = ws[14], ws[13], ws[17], ws[18]
    r, y, Jv = r_after, six[11], six[10]
    weld_closure(q, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p, ws, r, J)
    rr = 0.0
    for i in range(6):
        r_before[i] = r[i]
        rr += r[i] * r[i]
    if rr <= fallback * fallback:
        # one Gauss-Newton step (minimum norm, Eq. 7 with K = I), then r and J at the new q
        if not _min_norm(J, r, dq, D, y):
            return STATUS_SINGULAR
        for c in range(nv):
            q[c] -= dq[c]
        weld_closure(q, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R, weld_p, ws, r, J)
    else:
        # Mechanism.restore: Gauss-Newton until max |r_i| <= tol
        tol2 = tol * tol
        converged = False
        for it in range(max_iter + 1):
            if it > 0:
                weld_closure(q, parents, axes, idx_v, placement_R, placement_p, weld_joints, weld_R,
                         weld_p, ws, r, J)
            rr = 0.0
            big = 0.0
            for i in range(6):
                rr += r[i] * r[i]
                big = max(big, abs(r[i]))
            if rr <= tol2 or (rr <= 6.0 * tol2 and big <= tol):
                converged = True
                break
            if not math.isfinite(rr):
                break
            if not _min_norm(J, r, dq, D, y):
                return STATUS_SINGULAR
            for c in range(nv):
                q[c] -= dq[c]
        if not converged:
            return STATUS_NOT_RESTORED
    # the velocity made tangent: v -= J⁺ J v
    for i in range(6):
        s = 0.0
        for c in range(nv):
            s += J[i, c] * v[c]
        Jv[i] = s
    if not _min_norm(J, Jv, dq, D, y):
        return STATUS_SINGULAR
    for c in range(nv):
        v[c] -= dq[c]
    return STATUS_OK


@jit
def _law_torque(q, v, neg_k, neg_r, neg_m0, tau):
    """``tau[:n] = (-m0) + (-k) q + (-r) q̇`` on the law's ``n`` coordinates (``tau = -m``)."""
    for i in range(neg_k.shape[0]):
        tau[i] = (neg_m0[i] + neg_k[i] * q[i]) + neg_r[i] * v[i]


@jit
def _integrate(x, QVA, worst, gravity_rows, k_start, k_stop, n_samples, substeps, h, tol, fallback,
               neg_k, neg_r, neg_m0, parents, axes, idx_v, placement_R, placement_p, mass, lever,
               inertia, armature, weld_joints, weld_R, weld_p, baumgarte):
    """Output samples ``k_start`` to ``k_stop - 1`` of :func:`integrate`; returns ``(status, k)``.
    ``worst`` (2,) keeps the largest closure violation of the stored samples (m, rad)."""
    nv = armature.shape[0]
    n2 = 2 * nv
    ws = workspace(parents.shape[0], nv)
    xs = np.empty((4, n2))                             # RK4 stage states [q, v]
    ds = np.empty((4, n2))                             # their derivatives [v, q̈]
    tau = np.zeros(nv)
    acc = np.empty(nv)
    r_before = np.empty(6)
    r_after = np.empty(6)
    hh = 0.5 * h
    h6 = h / 6.0
    for k in range(k_start, k_stop):
        i2 = 2 * k * substeps
        # restore the closure at every output sample, then store [q, v, q̈] and check
        status = _restore_step(x[:nv], x[nv:], parents, axes, idx_v, placement_R, placement_p,
                               weld_joints, weld_R, weld_p, tol, fallback, 20, ws, r_before, r_after)
        if status != STATUS_OK:
            return status, k
        worst[0] = max(worst[0], math.sqrt(r_after[0] ** 2 + r_after[1] ** 2 + r_after[2] ** 2))
        worst[1] = max(worst[1], math.sqrt(r_after[3] ** 2 + r_after[4] ** 2 + r_after[5] ** 2))
        for j in range(substeps):
            if j > 0:
                i2 += 2
            # classical Runge-Kutta 4 (all joints revolute, so q + dq is exact): the stages at
            # x, x + (h/2) d1, x + (h/2) d2, x + h d3, the seat's motion at t, t + h/2, t + h
            for s in range(4):
                if s == 0:
                    for i in range(n2):
                        xs[0, i] = x[i]
                    row = i2
                else:
                    c = h if s == 3 else hh
                    for i in range(n2):
                        xs[s, i] = x[i] + ds[s - 1, i] * c
                    row = i2 + 1 if s < 3 else i2 + 2
                _law_torque(xs[s, :nv], xs[s, nv:], neg_k, neg_r, neg_m0, tau)
                if not _constrained_acceleration(xs[s, :nv], xs[s, nv:], tau, gravity_rows[row],
                                                 parents, axes, idx_v, placement_R, placement_p,
                                                 mass, lever, inertia, armature, weld_joints,
                                                 weld_R, weld_p, baumgarte, ws, acc):
                    return STATUS_SINGULAR, k
                for i in range(nv):
                    ds[s, i] = xs[s, nv + i]
                    ds[s, nv + i] = acc[i]
                if s == 0 and j == 0:
                    # the output sample: store [q, v, q̈], check, stop after the last
                    big = 0.0
                    finite = True
                    for i in range(nv):
                        QVA[k, i] = x[i]
                        QVA[k, nv + i] = x[nv + i]
                        QVA[k, n2 + i] = acc[i]
                        big = max(big, abs(x[i]))
                        if not math.isfinite(acc[i]):
                            finite = False
                    # diverged: a non-finite acceleration or |q_i| > 10 rad
                    if not finite or not big <= 10.0:
                        return STATUS_DIVERGED, k
                    if k == n_samples:
                        return STATUS_OK, k
            # x += (h/6) (d1 + 2 d2 + 2 d3 + d4), summed in that order
            for i in range(n2):
                x[i] += (((ds[0, i] + ds[1, i] * 2.0) + ds[2, i] * 2.0) + ds[3, i]) * h6
    return STATUS_OK, k_stop - 1


# ---------------------------------------------------------------------------------------------
# Python face


def _vector(a, n: int, name: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def constrained_acceleration(cm: CompiledModel, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                             gravity: np.ndarray) -> np.ndarray:
    """Constrained forward dynamics ``q̈`` (Pinocchio's ``constraintDynamics``), compiled.

    Parameters
    ----------
    cm : CompiledModel
    q, v : ndarray of shape (nv,)
        rad and rad/s.
    tau : ndarray of shape (nv,)
        N m, joint torques.
    gravity : ndarray of shape (3,)
        m/s^2, world: the total gravity of the mechanism's frame (``g - a_seat`` for the seat
        frame; Pinocchio's ``model.gravity.linear``).

    Returns
    -------
    ndarray of shape (nv,)
        rad/s^2.

    Raises
    ------
    ConfigurationError
        If the mass matrix or the weld's Delassus matrix is singular (a singular pose).
    """
    n = cm.nv
    out = np.empty(n)
    ws = workspace(cm.parents.shape[0], n)
    if not _constrained_acceleration(_vector(q, n, "q"), _vector(v, n, "v"), _vector(tau, n, "tau"),
                                     _vector(gravity, 3, "gravity"), *cm.arrays(), ws, out):
        raise ConfigurationError("the closed chain's KKT system is singular (the arm is at a singular pose)")
    return out


def closure(cm: CompiledModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closure residual and Jacobian of the weld at ``q`` (:meth:`Mechanism.closure_residual`,
    :meth:`Mechanism.closure_jacobian`), compiled.

    Parameters
    ----------
    cm : CompiledModel
    q : ndarray of shape (nv,)
        rad.

    Returns
    -------
    r : ndarray of shape (6,)
        ``-log6(c1Mc2)``: translation (m), rotation (rad).
    J : ndarray of shape (6, nv)
        Its Jacobian in the frame of ``c1`` (``LOCAL``).
    """
    r = np.empty(6)
    J = np.empty((6, cm.nv))
    a = cm.arrays()
    weld_closure(_vector(q, cm.nv, "q"), *a[:5], *a[9:12], workspace(cm.parents.shape[0], cm.nv), r, J)
    return r, J


def restore_step(cm: CompiledModel, q: np.ndarray, v: np.ndarray, tol: float = 1e-14,
                 fallback: float = 1e-9, max_iter: int = 20) -> np.ndarray:
    """:meth:`Mechanism.restore_step`, compiled: the state put back on the closure, in place.

    Parameters
    ----------
    cm : CompiledModel
    q, v : ndarray of shape (nv,), float64, contiguous
        rad and rad/s, modified in place.
    tol, fallback : float
        m and rad, as :meth:`Mechanism.restore_step`.
    max_iter : int
        Gauss-Newton iterations of the fallback (as :meth:`Mechanism.restore`).

    Returns
    -------
    ndarray of shape (6,)
        The closure residual before the step.

    Raises
    ------
    ConfigurationError
        If the projection does not converge or the closure Jacobian is singular.
    """
    for name, a in (("q", q), ("v", v)):
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == (cm.nv,)
                and a.flags.c_contiguous):
            raise ValueError(f"{name} must be a contiguous float64 array of shape ({cm.nv},)")
    r, r_after = np.empty(6), np.empty(6)
    a = cm.arrays()
    status = _restore_step(q, v, *a[:5], *a[9:12], float(tol), float(fallback), int(max_iter),
                           workspace(cm.parents.shape[0], cm.nv), r, r_after)
    _raise_status(status, None)
    return r


def _raise_status(status: int, time: float | None):
    at = "" if time is None else f" at t = {time:.3f} s"
    if status == STATUS_DIVERGED:
        raise SimulationError(f"simulation diverged{at}")
    if status == STATUS_NOT_RESTORED:
        raise ConfigurationError(f"closure projection did not converge{at}")
    if status == STATUS_SINGULAR:
        raise ConfigurationError(f"the closure Jacobian or the KKT system is singular{at} "
                                 "(the arm is at a singular pose)")


def integrate(cm: CompiledModel, law: JointLaw, q0: np.ndarray, gravity_rows: np.ndarray,
              n_samples: int, substeps: int, h: float, sample_rate: float,
              projection_tolerance: float = 1e-14, fallback: float = 1e-9, bar=None,
              chunk: int | None = None) -> tuple[np.ndarray, tuple[float, float]]:
    """The virtual experiment's integration loop, compiled (:func:`pilotdyn.simulation.experiment.simulate`).

    Classical fixed-step RK4 from ``q0`` at rest, the closure restored at every output sample
    (:func:`restore_step`), the linear law's torque ``tau = -(m0 + k q + r q̇)`` on its
    coordinates, the seat's motion entering as the total gravity of each stage.

    Parameters
    ----------
    cm : CompiledModel
    law : JointLaw
        A linear law (``law.is_linear``), preload included.
    q0 : ndarray of shape (nv,)
        rad, initial configuration (on the closure).
    gravity_rows : ndarray of shape (2 n_samples substeps + 1, 3)
        m/s^2, world: the total gravity ``g - a_seat`` on RK4's half-step grid.
    n_samples : int
        Output samples after the first.
    substeps : int
        RK4 steps per output sample.
    h : float
        s, RK4 step.
    sample_rate : float
        Hz (for the time in error messages and the progress bar).
    projection_tolerance, fallback : float
        m and rad, of the restore (:meth:`Mechanism.restore_step`).
    bar : tqdm-like, optional
        Progress bar (``n`` in seconds of record, ``refresh()``), updated every chunk.
    chunk : int, optional
        Output samples per compiled call (default: about 200 calls per run).

    Returns
    -------
    QVA : ndarray of shape (n_samples + 1, 3 nv)
        ``[q, v, q̈]`` of every output sample (rad, rad/s, rad/s^2).
    closure_violation : (float, float)
        Largest closure violation of the stored samples, ``|r|`` of the residual ``-log6``
        after the restore: translation (m), rotation (rad).

    Raises
    ------
    SimulationError
        If the integration diverges (a non-finite acceleration or a coordinate past 10 rad).
    ConfigurationError
        If the closure cannot be restored or the arm reaches a singular pose.
    """
    if not law.is_linear:
        raise ValueError(f"the compiled integration runs linear laws only, got {law.kind}")
    nv = cm.nv
    grav = np.ascontiguousarray(gravity_rows, dtype=float)
    if grav.ndim != 2 or grav.shape[1] != 3 or grav.shape[0] < 2 * n_samples * substeps + 1:
        raise ValueError(f"gravity_rows must have shape ({2 * n_samples * substeps + 1}, 3), got {grav.shape}")
    n_law = np.asarray(law.stiffness).shape[0]
    if n_law > nv:
        raise ValueError(f"the law has {n_law} coordinates, the mechanism {nv}")
    neg = [np.ascontiguousarray(-np.asarray(a, dtype=float).reshape(n_law))
           for a in (law.stiffness, law.damping, law.preload)]
    x = np.zeros(2 * nv)
    x[:nv] = _vector(q0, nv, "q0")
    QVA = np.empty((n_samples + 1, 3 * nv))
    worst = np.zeros(2)
    step = chunk if chunk is not None else max(1, n_samples // 200)
    arrays = cm.arrays()
    k = 0
    while k <= n_samples:
        stop = min(k + step, n_samples + 1)
        status, k_at = _integrate(x, QVA, worst, grav, k, stop, n_samples, int(substeps), float(h),
                                  float(projection_tolerance), float(fallback), *neg, *arrays)
        status = int(status)
        if status != STATUS_OK and not (np.all(np.isfinite(x)) and np.abs(x[:nv]).max() <= 10.0):
            status = STATUS_DIVERGED              # a singular KKT system of a state that blew up
        _raise_status(status, k_at / sample_rate)
        if bar is not None:
            bar.n = (stop - 1) / sample_rate
            bar.refresh()
        k = stop
    return QVA, (float(worst[0]), float(worst[1]))
