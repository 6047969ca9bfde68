"""Constrained forward dynamics of the arm on the collective, and the imposed law.

The equations of motion of the closed chain (one Pinocchio ``constraintDynamics`` call per
evaluation, the grasp kept by its reaction), the seat's acceleration entering as the
fictitious gravity ``g - a_seat`` (the mechanism is described in the seat frame, which
translates without rotating). With gravity, the imposed law carries the preload ``m0`` that
holds the initial configuration in static equilibrium (:func:`equilibrium_preload`).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pinocchio as pin

from ..checks import check_gravity
from .laws import JointLaw
from .mechanism import N_LAW, STANDARD_GRAVITY, Mechanism

__all__ = ["Dynamics", "gravity_vector", "gravity_on", "equilibrium_preload", "imposed_law", "forward_dynamics",
           "self_equilibrated"]


def gravity_vector(on) -> np.ndarray:
    """World gravity vector, on or off, or as given (``docs/conventions.md``).

    Parameters
    ----------
    on : bool or array_like of shape (3,)
        Whether gravity is on (standard gravity), or the gravity vector itself (m/s^2, world
        frame), e.g. an experiment file's ``gravity`` attribute.

    Returns
    -------
    ndarray of shape (3,)
        m/s^2, world frame: ``(0, 0, -9.80665)`` when ``on`` is true, zero when false, a
        copy of ``on`` when it is a vector.
    """
    if isinstance(on, (bool, np.bool_)):
        return np.array([0.0, 0.0, -STANDARD_GRAVITY]) if on else np.zeros(3)
    return np.array(on, dtype=float).reshape(3)


@contextmanager
def gravity_workspace(model: pin.Model):
    """Use ``model.gravity`` as a workspace inside a ``with`` block; restored on leaving it.

    Pinocchio's RNEA and regressors take gravity from the model: loops that set it per sample
    (``gravity - a_seat``) wrap themselves in this, so the mechanism leaves them unchanged
    whatever fails.

    Parameters
    ----------
    model : pinocchio.Model
        Its ``gravity.linear`` (m/s^2, world, shape (3,)) is saved on entry and put back on exit.
    """
    saved = model.gravity.linear.copy()
    try:
        yield model
    finally:
        model.gravity.linear = saved


def gravity_on(gravity) -> bool:
    """Whether a gravity vector is on (not zero): the library's one "with gravity?" test.

    Parameters
    ----------
    gravity : array_like of shape (3,)
        m/s^2, world frame (``docs/conventions.md``).

    Returns
    -------
    bool
        True when any component is non-zero; the printed "gravity on/off" and the choice of
        the ``-bias`` laws (a preload to identify) follow it.
    """
    return bool(np.any(check_gravity(gravity) != 0.0))




def equilibrium_preload(mechanism: Mechanism, gravity: np.ndarray) -> np.ndarray:
    """Preload ``m0`` (N m, shape (6,)) that holds the initial configuration under gravity.

    Static equilibrium at ``q0`` requires ``N^T (-P^T m0 - G(q0)) = 0``, with ``G`` the
    generalised gravity, ``N`` a basis of the closure's tangent space and ``P`` the
    selection of the six law coordinates (the grasp's reaction takes the rest). The loop
    leaves ``m0`` non-unique (2 equations, 6 unknowns); pilotdyn takes the minimum-norm
    solution: the smallest joint moments that hold the arm and, through the hand, the
    collective.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective, in its initial configuration ``q0``. Its
        ``model.gravity`` is set to ``gravity`` (left so on return).
    gravity : ndarray of shape (3,)
        m/s^2, world frame (normally :func:`gravity_vector` ``(True)``).

    Returns
    -------
    ndarray of shape (6,)
        N m, on the law coordinates in the order of
        :data:`pilotdyn.model.mechanism.LAW_COORDINATES`, with the law's sign (``m = m0 + ...``
        opposes the motion, ``tau = -m``). Zero when ``gravity`` is zero.
    """
    model = mechanism.model
    data = model.createData()
    model.gravity.linear = gravity
    q0 = mechanism.q0()
    G = pin.computeGeneralizedGravity(model, data, q0)
    N = mechanism.null_space(q0)
    A = N[:N_LAW].T  # (2, 6) = N^T P^T
    return -np.linalg.pinv(A) @ (N.T @ G)


def self_equilibrated(mechanism: Mechanism, moments: np.ndarray) -> np.ndarray:
    """The part of joint moments that the closed chain carries without moving (co-contraction).

    Moments ``m`` (law sign) load the degrees of freedom through ``N^T P^T m`` (2 of 6
    combinations); the rest, the null space of that map, is self-equilibrated: the arm and
    the collective stay at rest, the grasp reacts. The projection removes the 2 loading
    combinations, so ``q0`` stays a static equilibrium.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (its ``q0``).
    moments : ndarray of shape (6,)
        N m, on the law coordinates (:data:`pilotdyn.mechanism.LAW_COORDINATES`).

    Returns
    -------
    ndarray of shape (6,)
        N m, the self-equilibrated part (``N^T P^T m = 0``).
    """
    A = mechanism.null_space(mechanism.q0())[:N_LAW].T
    m = np.asarray(moments, dtype=float)
    return m - np.linalg.pinv(A) @ (A @ m)


def imposed_law(mechanism: Mechanism, law: JointLaw, gravity: np.ndarray,
                cocontraction: np.ndarray | None = None) -> JointLaw:
    """The law the experiment imposes: with gravity, given the equilibrium preload.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective, for :func:`equilibrium_preload`.
    law : JointLaw
        The scenario's law.
    gravity : ndarray of shape (3,)
        m/s^2, world frame (:func:`gravity_vector`).
    cocontraction : ndarray of shape (6,), optional
        N m, a co-contraction added to the preload: its self-equilibrated part
        (:func:`self_equilibrated`) is added to the minimum-norm equilibrium preload.

    Returns
    -------
    JointLaw
        ``law`` itself without gravity (a zero vector) or co-contraction; else
        ``law.with_preload(m0)`` (kind ``*-bias``), ``m0`` the :func:`equilibrium_preload` under
        ``gravity`` (zero without gravity) plus the co-contraction's self-equilibrated part.
    """
    g = check_gravity(gravity)
    if cocontraction is None or not np.any(np.asarray(cocontraction) != 0):
        if not np.any(g != 0.0):
            return law
        return law.with_preload(equilibrium_preload(mechanism, g))
    m0 = equilibrium_preload(mechanism, g) if np.any(g != 0.0) else np.zeros(N_LAW)
    return law.with_preload(m0 + self_equilibrated(mechanism, cocontraction))


class Dynamics:
    """Constrained forward dynamics q̈(q, q̇, a_seat), one Pinocchio call per evaluation.

    The hot path of :func:`simulate`'s ``pinocchio`` engine (24 000 evaluations for 30 s at
    5 ms steps; nonlinear laws and arm models the compiled engine of
    :mod:`pilotdyn.model.compiled` does not run), so it allocates
    nothing but Pinocchio's result: the fictitious gravity is written straight into
    ``model.gravity`` (a view on the model's memory) and the law's torque
    ``-(m0 + k q + r q̇)`` is formed in place as ``(-m0) + (-k) q + (-r) q̇``, which is the
    same floating-point number (negation is exact and rounding is sign-symmetric).
    A nonlinear law (polynomial, exponential, rate-dependent damping) writes its torque with
    :meth:`~pilotdyn.model.laws.JointLaw.torque_function` instead; the linear laws keep the
    path above, unchanged.
    """

    def __init__(self, mechanism: Mechanism, law: JointLaw, gravity: np.ndarray):
        self.model = mechanism.model
        self.data, self.cmodels, self.cdatas = mechanism.new_workspace()
        self.prox = pin.ProximalSettings(1e-12, 1e-10, 3)
        self.k, self.r, self.m0 = law.stiffness, law.damping, law.preload
        self.g = np.asarray(gravity, dtype=float)
        nv = self.model.nv
        self.tau = np.zeros(nv)
        self._tau_law = self.tau[:N_LAW]
        self._rv = np.empty(N_LAW)
        self._neg_k = -np.asarray(self.k, dtype=float)
        self._neg_r = -np.asarray(self.r, dtype=float)
        self._neg_m0 = -np.asarray(self.m0, dtype=float)
        # [-k, 0, 0, -r, 0, 0] against a stacked state [q, v]: both products in one call
        self._neg_kr = np.zeros(2 * nv)
        self._neg_kr[:N_LAW] = self._neg_k
        self._neg_kr[nv:nv + N_LAW] = self._neg_r
        self._kr_qv = np.empty(2 * nv)
        self._gravity = self._gravity_view()
        self._torque = None if law.is_linear else law.torque_function()

    def _gravity_view(self):
        """``model.gravity.linear`` as a writable view on the model, or None if not shared."""
        view = self.model.gravity.linear
        saved = view.copy()
        try:
            view[0] = saved[0] + 1.0
            shared = self.model.gravity.linear[0] == saved[0] + 1.0
        finally:
            self.model.gravity.linear = saved
        return view if shared else None

    def _set_gravity(self, a_seat):
        if self._gravity is not None:
            np.subtract(self.g, a_seat, out=self._gravity)
        else:
            self.model.gravity.linear = self.g - a_seat

    def __call__(self, q, v, a_seat):
        self._set_gravity(a_seat)
        tau = self._tau_law
        if self._torque is not None:
            self._torque(q[:N_LAW], v[:N_LAW], tau)
            return pin.constraintDynamics(self.model, self.data, q, v, self.tau, self.cmodels,
                                          self.cdatas, self.prox)
        np.multiply(self._neg_k, q[:N_LAW], out=tau)
        np.add(self._neg_m0, tau, out=tau)
        np.multiply(self._neg_r, v[:N_LAW], out=self._rv)
        np.add(tau, self._rv, out=tau)
        return pin.constraintDynamics(self.model, self.data, q, v, self.tau, self.cmodels,
                                      self.cdatas, self.prox)

    def stacked(self):
        """``evaluate(x, q, v, out, gravity)``: ``out[:] = q̈`` at the stacked state
        ``x = [q, v]`` (``q``, ``v`` its two halves, all preallocated views) under the total
        gravity ``gravity = g - a_seat``; the same numbers as ``self(q, v, a_seat)`` with
        fewer calls (the subtraction is done once for the whole seat-motion grid)."""
        model, data, cmodels, cdatas, prox = self.model, self.data, self.cmodels, self.cdatas, self.prox
        tau, tau_law, neg_m0, neg_kr, kr_qv = (self.tau, self._tau_law, self._neg_m0,
                                               self._neg_kr, self._kr_qv)
        kq, rv = kr_qv[:N_LAW], kr_qv[model.nv:model.nv + N_LAW]
        gview = self._gravity
        multiply, add = np.multiply, np.add
        constraint_dynamics = pin.constraintDynamics

        torque = self._torque
        if torque is not None:
            nv = model.nv
            ql, vl = slice(0, N_LAW), slice(nv, nv + N_LAW)

            def evaluate(x, q, v, out, gravity):
                if gview is None:
                    model.gravity.linear = gravity
                else:
                    gview[:] = gravity
                torque(x[ql], x[vl], tau_law)
                out[:] = constraint_dynamics(model, data, q, v, tau, cmodels, cdatas, prox)
        elif gview is None:
            def evaluate(x, q, v, out, gravity):
                model.gravity.linear = gravity
                multiply(neg_kr, x, kr_qv)
                add(neg_m0, kq, tau_law)
                add(tau_law, rv, tau_law)
                out[:] = constraint_dynamics(model, data, q, v, tau, cmodels, cdatas, prox)
        else:
            def evaluate(x, q, v, out, gravity):
                gview[:] = gravity
                multiply(neg_kr, x, kr_qv)
                add(neg_m0, kq, tau_law)
                add(tau_law, rv, tau_law)
                out[:] = constraint_dynamics(model, data, q, v, tau, cmodels, cdatas, prox)
        return evaluate


def forward_dynamics(mechanism: Mechanism, law: JointLaw, q: np.ndarray, v: np.ndarray,
                     seat_acceleration: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Accelerations (rad/s^2, shape (n, 8)) of the mechanism at given states.

    One constrained forward-dynamics evaluation per sample (the one :func:`simulate`
    integrates): the law's moments ``tau = -m`` on the six law coordinates, the closure of
    the grasp kept by its reaction, the seat's acceleration entering as the fictitious
    gravity ``gravity - seat_acceleration``.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective.
    law : JointLaw
        The law that acts on the joints, preload included (see :func:`imposed_law`).
    q, v : ndarray of shape (n, 8)
        Coordinates (rad) and rates (rad/s) relative to the seat, order of
        :data:`pilotdyn.model.mechanism.COORDINATES`; row ``i`` is sample ``i``.
    seat_acceleration : ndarray of shape (n, 3)
        m/s^2 of the seat reference point, world frame.
    gravity : ndarray of shape (3,)
        m/s^2, world frame (:func:`gravity_vector`).

    Returns
    -------
    ndarray of shape (n, 8)
        Accelerations ``q̈`` relative to the seat, rad/s^2, same order as ``q``.
    """
    dyn = Dynamics(mechanism, law, gravity)
    return np.array([dyn(qi, vi, ai) for qi, vi, ai in zip(q, v, seat_acceleration)])


