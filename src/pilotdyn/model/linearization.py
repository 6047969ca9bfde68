"""Linearised dynamics of the mechanism about its initial configuration.

The closure leaves 2 independent coordinates ``z`` (chosen by QR with column pivoting of the
closure Jacobian at ``q0``: the best-conditioned pair). The state ``(z, ż)`` is mapped on the
manifold (dependent coordinates by Newton, dependent rates from ``J q̇ = 0``), the
constrained forward dynamics (Pinocchio ``constraintDynamics``) gives ``z̈``, and central
finite differences give the 4x4 state matrix. This is the dynamics projected on the
closure's tangent space, gravity stiffness and the preload's geometric stiffness included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.optimize

from ..checks import check_gravity
from .dynamics import Dynamics, imposed_law
from .laws import JointLaw
from .mechanism import Mechanism

__all__ = ["LinearModel", "linearize", "Mode", "ModeMatch", "match_modes", "one_per_pair", "sort_modes"]


class Mode(NamedTuple):
    """A vibration mode: a complex-conjugate pole pair, or one real pole.

    The one mode type of pilotdyn: the linearised mechanism's modes
    (:meth:`LinearModel.modes`), the poles of a state-space model
    (:meth:`pilotdyn.validation.subspace.StateSpaceModel.poles`) and the poles identified
    from a response with their stabilisation check
    (:func:`pilotdyn.validation.subspace.identify_modes`) are all ``Mode``.

    Attributes
    ----------
    frequency_hz : float
        ``|s| / (2 π)``, Hz (the undamped natural frequency of the pair).
    damping_ratio : float
        ``-Re(s) / |s|``, dimensionless; 1 for a stable real pole, negative when
        unstable, 0 for a pole at the origin.
    stable_across_orders : bool or None
        Of a pole identified from a response: whether the models of the next two orders
        have a pole within the tolerances (stabilisation diagram); None when the mode was
        not checked (a linearised mode, the poles of one model).
    """

    frequency_hz: float
    damping_ratio: float
    stable_across_orders: bool | None = None

    @classmethod
    def of_pole(cls, s: complex) -> "Mode":
        """The mode of a continuous-time pole ``s`` (1/s); ``s = -inf`` gives ``(inf, 1)``."""
        mag = abs(s)
        if mag == 0.0:
            return cls(0.0, 0.0)
        if not np.isfinite(mag):          # discrete pole at z = 0: s -> -inf
            return cls(float("inf"), 1.0)
        return cls(float(mag / (2.0 * np.pi)), float(-s.real / mag))

    @property
    def pole(self) -> complex:
        """The pole ``s`` of the mode with ``Im(s) >= 0``, 1/s: the inverse of :meth:`of_pole`.

        ``s = ω (-ζ + j √(1 - ζ²))`` with ``ω = 2π f`` (rad/s) and ``ζ`` clipped to [-1, 1]; a
        real pole (``|ζ| = 1``) has ``Im(s) = 0``; ``f = inf`` gives ``-inf``.
        """
        w = 2.0 * np.pi * float(self.frequency_hz)
        if not np.isfinite(w):
            return complex(-np.inf, 0.0)
        z = float(np.clip(self.damping_ratio, -1.0, 1.0))
        return complex(-z * w, w * np.sqrt(1.0 - z * z))

    @property
    def unstable(self) -> bool:
        """``Re(s) > 0`` (a negative damping ratio): the pole is in the right half-plane."""
        return bool(self.damping_ratio < 0.0)

    @property
    def checked(self) -> bool:
        """Whether the mode carries the stabilisation check of an identified pole."""
        return self.stable_across_orders is not None

    def flags(self) -> str:
        """The marks of an identified pole: ``*`` not stable across orders, ``!`` unstable.

        Returns
        -------
        str
            ``""`` for a mode that was not checked (:attr:`checked`) and for a checked pole
            that is stable across orders and stable.
        """
        if not self.checked:
            return ""
        return ("*" if not self.stable_across_orders else "") + ("!" if self.unstable else "")

    def to_dict(self) -> dict:
        """JSON form: ``frequency_hz``, ``damping_ratio`` and, for a checked pole,
        ``stable_across_orders`` and ``unstable`` (``docs/validation.md``)."""
        out = {"frequency_hz": float(self.frequency_hz), "damping_ratio": float(self.damping_ratio)}
        if self.checked:
            out.update(stable_across_orders=bool(self.stable_across_orders), unstable=self.unstable)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "Mode":
        """The mode of a :meth:`to_dict` dict (``unstable`` follows from ``damping_ratio``)."""
        return cls(float(d["frequency_hz"]), float(d["damping_ratio"]), d.get("stable_across_orders"))


def sort_modes(modes) -> list[Mode]:
    """The one order of modes in pilotdyn: by frequency, then by damping ratio.

    The linearised mechanism's modes (:meth:`LinearModel.modes`) and a state-space model's
    poles (:meth:`pilotdyn.validation.subspace.StateSpaceModel.poles`, the identified ones)
    are listed in this order. Two sets of modes are compared through :func:`match_modes`,
    never by position: two modes of near-equal frequencies swap places in this order at the
    smallest error.

    Parameters
    ----------
    modes : iterable of Mode

    Returns
    -------
    list of Mode
        Ascending ``frequency_hz`` (Hz); equal frequencies by ascending ``damping_ratio``.
    """
    return sorted(modes, key=lambda m: (m.frequency_hz, m.damping_ratio))


@dataclass(frozen=True)
class ModeMatch:
    """Which estimated mode is paired with each reference mode (:func:`match_modes`).

    Attributes
    ----------
    reference : tuple of Mode
        The reference modes (e.g. the linearised mechanism's with the imposed law), in the
        order given.
    estimate : tuple of Mode
        The estimated modes (identified poles, another law's linearised modes), in the
        order given.
    index : tuple of (int or None)
        Per reference mode, in the reference's order: the index into ``estimate`` of its
        pair, None when it is unmatched.
    distance : tuple of (float or None)
        Per reference mode: ``|s_ref - s_est| / |s_ref|`` of its pair (dimensionless; ``s``
        the pole with ``Im(s) >= 0``, :attr:`Mode.pole`), None when it is unmatched.
    """

    reference: tuple
    estimate: tuple
    index: tuple
    distance: tuple

    @property
    def pairs(self) -> tuple:
        """``(reference mode, estimated mode)`` of every matched reference mode, in the
        reference's order."""
        return tuple((r, self.estimate[j]) for r, j in zip(self.reference, self.index) if j is not None)

    @property
    def unmatched_reference(self) -> tuple:
        """Indices into :attr:`reference` of the modes without a pair (ascending)."""
        return tuple(i for i, j in enumerate(self.index) if j is None)

    @property
    def unmatched_estimate(self) -> tuple:
        """Indices into :attr:`estimate` of the modes paired with no reference mode (ascending)."""
        used = set(j for j in self.index if j is not None)
        return tuple(j for j in range(len(self.estimate)) if j not in used)

    def errors(self) -> list:
        """Errors of the estimate on each reference mode, in the reference's order.

        Returns
        -------
        list of dict
            ``frequency_error_percent`` (``100 (f_est - f_ref) / f_ref``) and
            ``damping_ratio_error_percent`` (``100 (ζ_est - ζ_ref) / ζ_ref``), %; None for an
            unmatched reference mode or a zero reference value.
        """
        def pct(a, b):
            return 100.0 * (a - b) / b if b != 0.0 and np.isfinite(b) else None
        out = []
        for r, j in zip(self.reference, self.index):
            e = None if j is None else self.estimate[j]
            out.append({"frequency_error_percent": None if e is None else pct(e.frequency_hz, r.frequency_hz),
                        "damping_ratio_error_percent": None if e is None else pct(e.damping_ratio, r.damping_ratio)})
        return out


def _pole_distance(reference: Mode, estimate: Mode) -> float:
    """``|s_ref - s_est| / |s_ref|``; 0 between two poles at the origin or two at infinity; inf
    from a reference pole at the origin to any other, and from a pole at infinity to a finite one."""
    a, b = reference.pole, estimate.pole
    if not (np.isfinite(a) and np.isfinite(b)):
        return 0.0 if np.isinf(a.real) and np.isinf(b.real) else float("inf")
    if a == 0.0:
        return 0.0 if b == 0.0 else float("inf")
    return float(abs(a - b) / abs(a))


def match_modes(reference, estimate, tolerance: float | None = None) -> ModeMatch:
    """Pair estimated modes with reference modes by the least total distance of their poles.

    The pairing is an assignment (``scipy.optimize.linear_sum_assignment``) on the
    distance ``|s_ref - s_est| / |s_ref|`` between the poles (:attr:`Mode.pole`, 1/s, upper
    half-plane): one estimate per reference mode at most, the sum of the distances of the
    pairs the least. Unlike the k-th with the k-th of :func:`sort_modes`' order, it does not
    swap two modes of near-equal frequencies when a small error reverses their order. With
    unequal counts the extra modes of the longer list are left unmatched.

    Parameters
    ----------
    reference : iterable of Mode
        The modes compared against (frequency Hz, damping ratio), e.g. the linearised
        mechanism's with the imposed law.
    estimate : iterable of Mode
        The modes to pair with them (identified poles, another law's linearised modes).
    tolerance : float, optional
        Largest distance of a pair (dimensionless, ``>= 0``; e.g. 0.15: the poles within
        15 % of the reference pole's magnitude). The assignment then pairs as many modes
        within it as can be, then the least total distance; a reference mode with no
        estimate within it is unmatched. Default: no limit (every pair of finite distance).

    Returns
    -------
    ModeMatch
        The pairs in the reference's order (``index``, ``distance``, ``pairs``, ``errors()``)
        and which reference and estimated modes are unmatched.

    Raises
    ------
    ValueError
        (:class:`pilotdyn.errors.PilotdynError`) when ``tolerance`` is negative or not a number.
    """
    from ..errors import PilotdynError

    ref, est = tuple(reference), tuple(estimate)
    if tolerance is not None and not (np.isfinite(tolerance) and tolerance >= 0.0):
        raise PilotdynError(f"tolerance must be a non-negative number, got {tolerance!r}")
    limit = float("inf") if tolerance is None else float(tolerance)
    dist = np.array([[_pole_distance(r, e) for e in est] for r in ref], dtype=float).reshape(len(ref), len(est))
    allowed = np.isfinite(dist) & (dist <= limit)
    index = [None] * len(ref)
    if allowed.any():
        # a pair outside the limit costs more than any set of pairs inside it: the
        # assignment makes as many allowed pairs as it can, then the least total distance
        big = (min(dist.shape) + 1) * (float(dist[allowed].max()) + 1.0)
        rows, cols = scipy.optimize.linear_sum_assignment(np.where(allowed, dist, big))
        for i, j in zip(rows, cols):
            if allowed[i, j]:
                index[i] = int(j)
    return ModeMatch(reference=ref, estimate=est, index=tuple(index),
                     distance=tuple(None if j is None else float(dist[i, j]) for i, j in enumerate(index)))


def one_per_pair(eigenvalues) -> np.ndarray:
    """Keep one eigenvalue per complex-conjugate pair (Im > 0) and every real one.

    LAPACK returns the eigenvalues of a real matrix as exact conjugate pairs and real
    eigenvalues with an imaginary part exactly zero, so no tolerance is needed.

    Parameters
    ----------
    eigenvalues : array_like of shape (n,)
        The eigenvalues of a real matrix (continuous poles, 1/s, or discrete ones).

    Returns
    -------
    ndarray of shape (m,), complex
        Those with ``Im >= 0``, in their given order.
    """
    eigenvalues = np.asarray(eigenvalues, dtype=complex)
    return eigenvalues[eigenvalues.imag >= 0.0]


@dataclass(frozen=True)
class LinearModel:
    """Linearised mechanism ``d/dt [z, ż] = A [z, ż] + B a_seat``.

    Attributes
    ----------
    A : ndarray of shape (4, 4)
    B : ndarray of shape (4, 3)
        Response to the seat acceleration (m/s^2, world).
    independent : tuple of int
        Indices (into the 8 coordinates) of ``z``.
    coordinate_map : ndarray of shape (8, 2)
        ``dq/dz`` at the initial configuration: all 8 coordinates from the independent ones.
    """

    A: np.ndarray
    B: np.ndarray
    independent: tuple
    coordinate_map: np.ndarray

    def feedthrough(self, axis: int = 2):
        """Biodynamic feedthrough state space: seat acceleration (m/s^2, world ``axis``) to
        collective rotation (rad).

        Returns
        -------
        A : (4, 4), B : (4, 1), C : (1, 4), D : (1, 1)
            Continuous time; state ``[z, ż]``.
        """
        C = np.zeros((1, 4))
        C[0, :2] = self.coordinate_map[7]
        return self.A, self.B[:, axis:axis + 1], C, np.zeros((1, 1))

    def frequency_response(self, f_hz: np.ndarray, axis: int = 2) -> np.ndarray:
        """Feedthrough ``collective angle / seat acceleration`` (rad per m/s^2) at ``f_hz``."""
        A, B, C, D = self.feedthrough(axis)
        eye = np.eye(A.shape[0])
        return np.array([(C @ np.linalg.solve(2j * np.pi * f * eye - A, B) + D)[0, 0] for f in f_hz])

    def modes(self) -> list[Mode]:
        """Modes (one per complex pair; real poles as overdamped), in :func:`sort_modes`' order."""
        return sort_modes(Mode.of_pole(complex(s)) for s in one_per_pair(np.linalg.eigvals(self.A)))


def linearize(mechanism: Mechanism, law: JointLaw, gravity: np.ndarray, step: float = 1e-6,
              preload: str = "equilibrium") -> LinearModel:
    """Linearise the constrained dynamics about the initial configuration.

    Parameters
    ----------
    mechanism : Mechanism
    law : JointLaw
        With gravity it is given the equilibrium preload, as in the simulation.
    gravity : ndarray of shape (3,)
        m/s^2, world frame (``(0, 0, -9.80665)`` or zero; :func:`pilotdyn.model.dynamics.gravity_vector`).
    step : float
        Finite-difference step (rad, rad/s, m/s^2).
    preload : {'equilibrium', 'law'}
        As in :func:`pilotdyn.simulation.experiment.simulate`: with 'law' an identified preload is kept
        (the initial configuration is then an equilibrium only as far as that preload is).
    """
    g = check_gravity(gravity)
    if preload == "equilibrium":
        law = imposed_law(mechanism, law, g)
    dyn = Dynamics(mechanism, law, g)
    q0 = mechanism.q0()
    J0 = mechanism.closure_jacobian(q0)
    _, _, piv = scipy.linalg.qr(J0, pivoting=True)
    dep, ind = np.sort(piv[:J0.shape[0]]), np.sort(piv[J0.shape[0]:])
    data = mechanism.model.createData()
    cdata = mechanism.constraint.createData()

    def full_state(z, zd):
        q = q0.copy()
        q[ind] = z
        for _ in range(30):
            r = mechanism.closure_residual(q, data, cdata)
            if np.max(np.abs(r)) < 1e-14:
                break
            J = mechanism.closure_jacobian(q, data, cdata)
            q[dep] -= np.linalg.solve(J[:, dep], r)
        J = mechanism.closure_jacobian(q, data, cdata)
        v = np.zeros_like(q)
        v[ind] = zd
        v[dep] = -np.linalg.solve(J[:, dep], J[:, ind] @ zd)
        return q, v

    def zdd(x, a_seat):
        q, v = full_state(x[:2], x[2:])
        return dyn(q, v, a_seat)[ind]

    x0 = np.zeros(4)
    a0 = np.zeros(3)
    A = np.zeros((4, 4))
    A[:2, 2:] = np.eye(2)
    for j in range(4):
        e = np.zeros(4)
        e[j] = step
        A[2:, j] = (zdd(x0 + e, a0) - zdd(x0 - e, a0)) / (2 * step)
    B = np.zeros((4, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = step
        B[2:, j] = (zdd(x0, e) - zdd(x0, -e)) / (2 * step)
    T = np.zeros((q0.size, 2))
    T[ind] = np.eye(2)
    T[dep] = -np.linalg.solve(J0[:, dep], J0[:, ind])
    return LinearModel(A=A, B=B, independent=tuple(int(i) for i in ind), coordinate_map=T)
