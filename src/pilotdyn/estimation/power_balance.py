"""Power balance of the arm-collective system (paper Section 3, Eqs. 10-17).

``dE_k/dt = Pi_g + Pi_b + Pi_j``  (Eq. 10), for the bodies of the mechanism in absolute
(world) motion, the seat translating with velocity ``v_s`` and acceleration ``a_s``:

* ``E_k``  kinetic energy, from Pinocchio's mass matrix and centre of mass (Eq. 11);
* ``Pi_g = M g . v_cm``                                   (Eq. 12);
* ``Pi_b = (sum beta_dot - M g) . v_s`` with ``sum beta_dot = M a_cm`` (Eqs. 13-16): the
  power of the force that drives the seat, written from the whole system's balance so that
  the unknown hand-collective force cancels;
* ``Pi_j = dE_k/dt - Pi_g - Pi_b``                          (Eq. 17).

With the motion relative to the seat ``(q, q̇, q̈)``, Eq. 17 reduces exactly to
``Pi_j = q̇ . RNEA(q, q̇, q̈; gravity = g - a_s)``: the generalised forces that the motion
requires, with the seat's acceleration as a fictitious gravity, times the rates. The
closure's reactions do no work (``J q̇ = 0``), so on an exact motion ``Pi_j`` is the power
of the joint laws, ``-m . q̇`` (Eq. 20).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..model.dynamics import gravity_workspace
from ..model.mechanism import Mechanism

__all__ = ["PowerBalance", "power_balance", "joint_power", "joint_power_rnea"]


@dataclass(frozen=True)
class PowerBalance:
    """Terms of Eq. 10 per sample, W (energy in J), shape (n,) each."""

    kinetic_energy: np.ndarray
    kinetic_energy_rate: np.ndarray
    gravity_power: np.ndarray
    base_power: np.ndarray
    joint_power: np.ndarray


def joint_power(mechanism: Mechanism, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                seat_acceleration: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Power of the deformable joints from the motion (Eq. 17), W, shape (n,).

    ``q̇ . RNEA`` is the rate of the bodies' kinetic energy relative to the seat minus the
    power of the total gravity, body by body (the gyroscopic term does no work):
    ``Pi_j = sum_b m_b v_b . (a_b - g_tot) + omega_b . I_b alpha_b``, with ``v_b``, ``a_b`` the
    velocity and acceleration of body ``b``'s centre of mass, ``omega_b``, ``alpha_b`` its
    angular velocity and acceleration, ``I_b`` its inertia about the centre of mass (world
    axes) and ``g_tot = gravity - a_seat``. Evaluated for all samples at once by a forward
    recursion over the joints (:mod:`pilotdyn.model.kinematics` placements); an arm model with
    joints the batch kinematics does not support is evaluated sample by sample with
    Pinocchio's RNEA. The two agree to round-off (``tests/test_estimation_power_balance.py``).

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective. Its ``model.gravity`` is used as workspace and restored.
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), rates (rad/s), accelerations (rad/s^2) relative to the seat.
    seat_acceleration : ndarray of shape (n, 3)
        m/s^2, world.
    gravity : ndarray of shape (3,)
        m/s^2, world.

    Returns
    -------
    ndarray of shape (n,)
        W, ``Pi_j = q̇ . RNEA(q, q̇, q̈; gravity = gravity - a_seat)`` (module docstring):
        the power that the joint moments put into the mechanism, ``-m . q̇`` on an exact
        motion (negative on average for a damper, ``docs/conventions.md``).
    """
    from ..errors import ConfigurationError
    from ..model.kinematics import batch_kinematics, cross_rows

    q, v, a = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, v, a))
    try:
        bk = batch_kinematics(mechanism)
    except ConfigurationError:
        return joint_power_rnea(mechanism, q, v, a, seat_acceleration, gravity)
    g_tot = np.asarray(gravity, dtype=float) - np.asarray(seat_acceleration, dtype=float)
    pl = bk.placements(q)
    model = mechanism.model
    n = q.shape[0]
    zero = np.zeros((n, 3))
    omega, alpha, vel, acc = [zero] * model.njoints, [zero] * model.njoints, [zero] * model.njoints, \
        [zero] * model.njoints                           # of each joint's body, its origin's
    out = np.zeros(n)
    for j in range(1, model.njoints):
        par, col = bk.parents[j], bk.idx_q[j]
        z, qd, qdd = pl.axis[j], v[:, col, None], a[:, col, None]
        arm = pl.p[j] - pl.p[par]                        # the joint's origin is fixed to its parent
        w_p = omega[par]
        vel[j] = vel[par] + cross_rows(w_p, arm)
        acc[j] = acc[par] + cross_rows(alpha[par], arm) + cross_rows(w_p, cross_rows(w_p, arm))
        omega[j] = w_p + z * qd
        alpha[j] = alpha[par] + z * qdd + cross_rows(w_p, z) * qd
        inertia = model.inertias[j]
        if inertia.mass == 0.0:
            continue
        R = pl.R[j]
        r = np.einsum("nij,j->ni", R, inertia.lever)    # origin to centre of mass, world
        w, al = omega[j], alpha[j]
        v_c = vel[j] + cross_rows(w, r)
        a_c = acc[j] + cross_rows(al, r) + cross_rows(w, cross_rows(w, r))
        w_local = np.einsum("nji,nj->ni", R, w)
        al_local = np.einsum("nji,nj->ni", R, al)
        out += inertia.mass * np.einsum("ni,ni->n", v_c, a_c - g_tot)
        out += np.einsum("ni,ij,nj->n", w_local, np.asarray(inertia.inertia), al_local)
    return out


def joint_power_rnea(mechanism: Mechanism, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                     seat_acceleration: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """:func:`joint_power` sample by sample with Pinocchio's RNEA.

    The reference of :func:`joint_power`, and its route for arm models whose joints the
    batch kinematics does not support.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective. Its ``model.gravity`` is used as workspace and restored.
    q, v, a : ndarray of shape (n, 8)
        Coordinates (rad), rates (rad/s), accelerations (rad/s^2) relative to the seat.
    seat_acceleration : ndarray of shape (n, 3)
        m/s^2, world.
    gravity : ndarray of shape (3,)
        m/s^2, world.

    Returns
    -------
    ndarray of shape (n,)
        W, ``q̇ . RNEA(q, q̇, q̈; gravity = gravity - a_seat)`` per sample.
    """
    model = mechanism.model
    data = model.createData()
    out = np.empty(q.shape[0])
    with gravity_workspace(model):
        for i in range(q.shape[0]):
            model.gravity.linear = gravity - seat_acceleration[i]
            out[i] = v[i] @ pin.rnea(model, data, q[i], v[i], a[i])
    return out


def power_balance(mechanism: Mechanism, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                  seat_velocity: np.ndarray, seat_acceleration: np.ndarray,
                  gravity: np.ndarray) -> PowerBalance:
    """Every term of the power balance (Eqs. 10-17) along a motion.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective. Its ``model.gravity`` is used as workspace and restored.
    q, v, a : ndarray of shape (n, 8)
        Relative to the seat (rad, rad/s, rad/s^2).
    seat_velocity, seat_acceleration : ndarray of shape (n, 3)
        m/s and m/s^2, world.
    gravity : ndarray of shape (3,)
        m/s^2, world.

    Returns
    -------
    PowerBalance
        Each term, shape (n,): absolute kinetic energy (J) and its rate, gravity power, base
        power and joint power (W).
    """
    model = mechanism.model
    data = model.createData()
    n = q.shape[0]
    ek = np.empty(n)
    ek_rate = np.empty(n)
    vcom = np.empty((n, 3))
    acom = np.empty((n, 3))
    with gravity_workspace(model):
        model.gravity.linear = np.zeros(3)
        for i in range(n):
            pin.centerOfMass(model, data, q[i], v[i], a[i])
            vcom[i] = data.vcom[0]
            acom[i] = data.acom[0]
            ek[i] = 0.5 * v[i] @ pin.crba(model, data, q[i]) @ v[i]
            # d/dt of the relative kinetic energy: q̇ . (M q̈ + C q̇)
            ek_rate[i] = v[i] @ pin.rnea(model, data, q[i], v[i], a[i])
    mass = data.mass[0]
    vs, as_ = seat_velocity, seat_acceleration
    # absolute kinetic energy and its rate (Eq. 11): relative + transport terms
    ek_abs = ek + mass * np.sum(vs * vcom, axis=1) + 0.5 * mass * np.sum(vs * vs, axis=1)
    ek_rate_abs = ek_rate + mass * np.sum(as_ * vcom + vs * acom + vs * as_, axis=1)
    pg = mass * (vcom + vs) @ gravity                                        # Eq. 12
    pb = mass * np.sum((acom + as_ - gravity[None, :]) * vs, axis=1)       # Eq. 16
    pj = ek_rate_abs - pg - pb                                               # Eq. 17
    return PowerBalance(kinetic_energy=ek_abs, kinetic_energy_rate=ek_rate_abs,
                        gravity_power=pg, base_power=pb, joint_power=pj)
