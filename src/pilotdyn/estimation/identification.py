"""Identification of the joint laws by the power balance (paper Eqs. 19-24).

``Pi_j`` comes from the motion through the power balance (Eq. 17,
:func:`pilotdyn.estimation.power_balance.joint_power`); the law's regressor ``A`` (Eq. 22-23) comes from
the same :class:`~pilotdyn.model.laws.JointLaw` object the simulation uses. The least-squares
problem ``min ||A p - Pi_j||`` (Eq. 19) is solved by SVD on column-scaled ``A``, never by
the normal equations of Eq. 24, which square the condition number.

Standard errors: the larger of the ordinary least-squares one, ``sigma^2 (A^T A)^-1`` with
``sigma^2 = ||r||^2 / (n - n_p)``, and a delete-one-block jackknife over 10 contiguous blocks
of the record. The OLS figure assumes white residuals; a power balance from reconstructed
motion has coloured, partly systematic residuals, for which OLS is far too optimistic on an
ill-conditioned regressor (measured on the Table 9 case: 5 % error on the shoulder damping
against an OLS standard error of 0.05 %). The jackknife sees how much the estimate moves
with the part of the record it is fitted on, which is what an ill-conditioned direction
does. A parameter whose standard error exceeds 10 % of its
value is flagged ``poorly_identifiable``; a negative stiffness or damping ``non_physical``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError
from ..model.laws import NON_NEGATIVE, NONLINEAR, JointLaw, parameter_layout
from ..model.mechanism import N_LAW, Mechanism
from .identifiability import Identifiability, analyse_regressor
from .power_balance import joint_power
from .reconstruction import Motion

__all__ = ["Identification", "identify_power_balance", "identify_equilibrium_preload", "FLAG_ABBREVIATIONS",
           "equilibrium_preload_basis", "METHODS", "law_regressor"]

POORLY_IDENTIFIABLE = 0.10
#: parameters whose power is dissipated by the law's damping (``damping_power``)
DAMPINGS = ("r", "r2")
#: starting values of the exponential law's curvature theta (rad) for the nonlinear fit
THETA_STARTS = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 10.0, 100.0)
THETA_BOUNDS = (1e-4, 1e3)
#: |correlation| of two estimates from which they are flagged ``correlated``.
CORRELATED = 0.95
#: Short forms of the flags in printed tables.
FLAG_ABBREVIATIONS = {"poorly_identifiable": "poor", "non_physical": "NONPHYS", "correlated": "corr",
                      "undetermined_combination": "undet", "alignment_dominated": "align",
                      "model_dominated": "model", "records_inconsistent": "inconsist"}


def _correlated_partners(params, correlation: np.ndarray, i: int) -> list[int]:
    """Indices of the stiffnesses and dampings whose estimates correlate with parameter
    ``i``'s by at least :data:`CORRELATED` (none for a preload)."""
    if params[i].name == "m0":
        return []
    return [j for j in range(len(params)) if j != i and params[j].name != "m0"
            and abs(correlation[i, j]) >= CORRELATED]


@dataclass(frozen=True)
class Identification:
    """Result of an identification.

    Attributes
    ----------
    law : JointLaw
        Identified law.
    stderr : ndarray of shape (n_p,)
        Standard error of each parameter (same units).
    flags : tuple of tuple of str
        Per parameter: ``poorly_identifiable``, ``non_physical``, ``correlated`` (its
        estimate's correlation with another parameter's is at least :data:`CORRELATED` in
        magnitude: the experiment determines a combination of the two better than either).
    residual_rms : float
        W, RMS of ``A p - Pi_j``.
    condition_number : float
        Of the column-scaled regressor.
    method, motion : str
    n_samples : int
    correlation : ndarray of shape (n_p, n_p), optional
        Correlation of the estimates implied by the regressor, ``(A^T A)^-1`` normalised
        (the same for any noise level; it says which parameters the record cannot tell apart).
        ``correlated`` and :meth:`correlated_with` consider the stiffnesses and dampings only
        (the restricted preloads are combinations of two unknowns by construction).
    damping_weights : ndarray of shape (n_p,), optional
        ``g`` with ``g . p`` the mean power the law's dampings dissipate along the record (W):
        minus the record mean of the damping columns of the power regressor, zero on the other
        parameters (Eq. 22's ``r`` columns, ``q̇_c²``).
    damping_power_stderr : float, optional
        W, standard error of ``g . p`` (the larger of the least-squares and the jackknife one).
    identifiability : Identifiability, optional
        The scaled regressor's singular values and the parameter combinations each determines
        (:mod:`pilotdyn.estimation.identifiability`); a parameter loading on an undetermined
        combination carries the flag ``undetermined_combination``.
    stderr_parts : dict, optional
        {part: ndarray of shape (n_p,)}: the standard errors ``stderr`` adds in quadrature when
        input uncertainties were propagated (:meth:`with_propagated`): ``fit`` (the residual's:
        least squares or jackknife) and e.g. ``alignment``; with the inertia estimated,
        ``fit`` (the factors held at their estimate) and ``model`` (what their posterior
        uncertainty adds).
    inertia : InertiaEstimate, optional
        With ``inertia`` given to :func:`identify_power_balance`: the body's inertial factors
        estimated with the law (:mod:`pilotdyn.estimation.inertia`).
    """

    law: JointLaw
    stderr: np.ndarray
    flags: tuple
    residual_rms: float
    condition_number: float
    method: str
    motion: str
    n_samples: int
    correlation: np.ndarray | None = None
    damping_weights: np.ndarray | None = None
    damping_power_stderr: float | None = None
    identifiability: Identifiability | None = None
    stderr_parts: dict | None = None
    inertia: object = None

    def with_propagated(self, part: str, stderr: np.ndarray, dominated: float = 0.5) -> "Identification":
        """This result with a propagated standard error added in quadrature.

        Parameters
        ----------
        part : str
            Its name (``alignment``, ``model``...).
        stderr : ndarray of shape (n_p,)
            The propagated standard error of each parameter (its unit).
        dominated : float
            A parameter whose ``part`` share of the total variance exceeds this gets the flag
            ``{part}_dominated``.

        Returns
        -------
        Identification
            ``stderr`` the total, ``stderr_parts`` the parts, ``poorly_identifiable`` redone
            on the total.
        """
        from dataclasses import replace

        stderr = np.asarray(stderr, dtype=float)
        parts = dict(self.stderr_parts or {"fit": self.stderr})
        parts[part] = stderr
        total = np.sqrt(self.stderr**2 + stderr**2)
        flags = []
        for i, f in enumerate(self.flags):
            f = [x for x in f if x != "poorly_identifiable"]
            if total[i] > POORLY_IDENTIFIABLE * abs(self.law.values[i]):
                f.insert(0, "poorly_identifiable")
            if total[i] > 0 and stderr[i] ** 2 > dominated * total[i] ** 2:
                f.append(f"{part}_dominated")
            flags.append(tuple(f))
        return replace(self, stderr=total, stderr_parts=parts, flags=tuple(flags))

    @property
    def damping_power(self) -> float | None:
        """W, mean power dissipated by the identified dampings along the record.

        Correlated dampings (heave only: elbow and shoulder) can each be poorly determined
        while this combination, what the feedthrough feels, is determined to a fraction of a
        percent (docs/identification.md)."""
        if self.damping_weights is None:
            return None
        return float(self.damping_weights @ self.law.values)

    def correlated_with(self, i: int) -> list[str]:
        """Labels of the parameters whose estimates correlate with parameter ``i``'s by at
        least :data:`CORRELATED` in magnitude."""
        if self.correlation is None:
            return []
        params = self.law.parameters
        return [params[j].label for j in _correlated_partners(params, self.correlation, i)]

    def to_dict(self, imposed: JointLaw | None = None) -> dict:
        """The RESULT.json content (``docs/identification.md``, "RESULT.json")."""
        params = []
        imposed_values = None
        if imposed is not None:
            # the imposed law's value of each identified parameter; a preload the identified
            # law lacks (CL1 against a preloaded truth) is left out of the comparison
            values = [imposed.parameter_value(p) for p in self.law.parameters]
            if all(v is not None for v in values):
                imposed_values = values
        for i, p in enumerate(self.law.parameters):
            entry = {"joint": p.joint, "coordinate": p.coordinate, "name": p.name, "unit": p.unit,
                     "value": float(self.law.values[i]), "stderr": float(self.stderr[i]),
                     "flags": list(self.flags[i])}
            for part, se in (self.stderr_parts or {}).items():
                entry[f"stderr_{part}"] = float(se[i])
            if self.correlation is not None:
                entry["correlated_with"] = {
                    self.law.parameters[j].label: float(self.correlation[i, j])
                    for j in _correlated_partners(self.law.parameters, self.correlation, i)}
            if imposed_values is not None:
                ref = float(imposed_values[i])
                entry["imposed"] = ref
                entry["error_percent"] = (100.0 * (entry["value"] - ref) / ref) if ref != 0 else None
            params.append(entry)
        out = {"law": self.law.kind, "method": self.method, "motion": self.motion,
               "residual_rms": self.residual_rms, "condition_number": self.condition_number,
               "n_samples": self.n_samples, "parameters": params}
        if self.damping_weights is not None:
            dp = {"value": self.damping_power, "stderr": self.damping_power_stderr, "unit": "W"}
            if imposed_values is not None:
                ref = float(self.damping_weights @ np.asarray(imposed_values, dtype=float))
                dp["imposed"] = ref
                dp["error_percent"] = 100.0 * (dp["value"] - ref) / ref if ref != 0 else None
            out["damping_power"] = dp
        if self.identifiability is not None:
            out["identifiability"] = self.identifiability.to_dict()
        out["inertia"] = self.inertia.to_dict() if self.inertia is not None else {"mode": "nominal"}
        return out


def equilibrium_preload_basis(mechanism: Mechanism) -> np.ndarray:
    """Orthonormal basis (6, 2) of the preloads that load the degrees of freedom at ``q0``.

    A preload ``m0`` acts on the two degrees of freedom through ``N^T P^T m0`` (``N`` the
    closure's tangent basis at ``q0``, ``P`` the selection of the six law coordinates); the
    four combinations in the null space of that 2 x 6 map load only the grasp. The basis is the
    row space of the map: the minimum-norm preloads, the convention of
    :func:`pilotdyn.simulation.experiment.equilibrium_preload`.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective; the map is taken at its initial configuration ``q0``.

    Returns
    -------
    ndarray of shape (6, 2)
        Orthonormal columns, on the law coordinates in the order of
        :data:`pilotdyn.model.mechanism.LAW_COORDINATES` (dimensionless: a preload is
        ``m0 = basis @ c`` with ``c`` in N m).
    """
    A = mechanism.null_space(mechanism.q0())[:N_LAW].T
    return np.linalg.svd(A)[2][:A.shape[0]].T


def identify_power_balance(mechanism: Mechanism, motion: Motion, kind: str, gravity: np.ndarray,
                           trim: float = 1.0, preload: str = "free", inertia: float | None = None) -> Identification:
    """Identify a law's parameters from a motion by the power balance.

    Parameters
    ----------
    mechanism : Mechanism
    motion : Motion
    kind : str
        A law of :data:`pilotdyn.model.laws.LAW_KINDS` (linear, polynomial, exponential, rate-dependent damping).
    gravity : ndarray of shape (3,)
        m/s^2, world.
    trim : float
        s, start-up discarded (the excitation's ramp).
    preload : {'free', 'equilibrium'}
        For the ``-bias`` laws: one free preload per coordinate (the paper's CL2), or the
        preload restricted to :func:`equilibrium_preload_basis` (method
        ``power-balance-equilibrium``). The four grasp-only combinations do no work at ``q0``
        and away from it act like a geometric stiffness that cannot be told from ``k``: left
        free they make the regressor singular to about 1e-9, which any noise turns into
        stiffness errors of thousands of %. Restricting them assumes the pilot's preload is the
        minimum-norm one, which is the simulation's convention, not a physiological fact.
    inertia : float or ndarray of shape (10,), optional
        ``--inertia estimate``: the prior relative standard deviation of the body's inertial
        factors (``--body-uncertainty``, ``--collective-uncertainty``; one, or one per
        :data:`~pilotdyn.estimation.body_uncertainty.BODY_QUANTITIES`); the factors are estimated with the law, regularised
        towards the nominal body (:func:`_inertia_fit`). Laws linear in their parameters only.

    Returns
    -------
    Identification
    """
    if preload not in ("free", "equilibrium"):
        raise IdentificationError(f"preload must be 'free' or 'equilibrium', got {preload!r}")
    params, sel = parameter_layout(kind)
    keep = motion.time >= motion.time[0] + trim
    n = int(keep.sum())
    if n <= 2 * len(params):
        raise IdentificationError(f"the record has {n} samples after the {trim} s start-up, too few for "
                            f"the {len(params)} parameters of law {kind}")
    q, v, a = motion.q[keep], motion.v[keep], motion.a[keep]
    if inertia is None:
        pj = joint_power(mechanism, q, v, a, motion.seat_acceleration[keep], gravity)     # Eq. 17
    else:
        from .inertia import inertial_parameters, power_inertia_regressor

        if not JointLaw(kind, np.ones(len(params))).linear_mask.all():
            raise IdentificationError(f"--inertia estimate needs a law linear in its parameters, not {kind}")
        phi = power_inertia_regressor(mechanism, q, v, a, motion.seat_acceleration[keep], gravity)
        pj = phi @ inertial_parameters(mechanism)                                        # Eq. 17
    # unknowns theta with p = T theta: T = I, or the preload columns through the basis
    T = np.eye(len(params))
    method = "power-balance"
    is_m0 = np.array([p.name == "m0" for p in params])
    if preload == "equilibrium" and is_m0.any():
        Z = equilibrium_preload_basis(mechanism)[np.argmax(sel[is_m0], axis=1)]
        T = np.zeros((len(params), int((~is_m0).sum()) + Z.shape[1]))
        T[np.flatnonzero(~is_m0), np.arange(int((~is_m0).sum()))] = 1.0
        T[np.flatnonzero(is_m0), int((~is_m0).sum()):] = Z
        method = "power-balance-equilibrium"
    A, pj_fit, u_hat = law_regressor(kind, q[:, :N_LAW], v[:, :N_LAW], pj, T)              # Eqs. 22-23
    B = A @ T
    scale = np.linalg.norm(B, axis=0)
    if np.any(scale == 0):
        raise IdentificationError(f"parameter {params[int(np.argmin(scale))].label} is not excited by the motion")
    Bs = B / scale
    U, s, Vt = np.linalg.svd(Bs, full_matrices=False)
    theta = Vt.T @ ((U.T @ pj) / s) / scale if u_hat is None else u_hat                # Eq. 19
    estimate = parts = None
    if inertia is None:
        resid = B @ theta - pj_fit
        sigma2 = float(resid @ resid) / max(n - B.shape[1], 1)
        cov_theta = ((Vt.T / s**2) @ Vt) / np.outer(scale, scale) * sigma2
        jack = _jackknife_estimates(Bs, pj_fit, scale, T, blocks=10)
    else:
        theta, cov_theta, cov_fit, resid, jack, estimate = _inertia_fit(B, pj, phi, mechanism, inertia, T)
    p = T @ theta
    cov_p = T @ cov_theta @ T.T
    stderr_ols = np.sqrt(np.diag(cov_p))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = cov_p / np.outer(stderr_ols, stderr_ols)
    correlation = np.where(np.isfinite(correlation), np.clip(correlation, -1.0, 1.0), 0.0)
    stderr = np.maximum(stderr_ols, _jackknife_spread(jack))
    if estimate is not None:
        se_fit = np.sqrt(np.diag(T @ cov_fit @ T.T))
        parts = {"fit": se_fit, "model": np.sqrt(np.clip(stderr**2 - se_fit**2, 0.0, None))}
    is_r = np.array([prm.name in DAMPINGS for prm in params])
    damping_weights = np.where(is_r, -A.mean(axis=0), 0.0)                              # mean of q̇_c²
    damping_stderr = float(max(np.sqrt(damping_weights @ cov_p @ damping_weights),
                               _jackknife_spread(jack @ damping_weights)))
    labels = [prm.label for prm, m in zip(params, is_m0) if not (m and T.shape[1] != len(params))]
    labels += [f"m0_eq{j + 1}" for j in range(T.shape[1] - len(labels))]
    ident = analyse_regressor(B, pj_fit, theta, labels)
    undetermined = ident.flagged()
    flags = []
    for i, (prm, value, err) in enumerate(zip(params, p, stderr)):
        f = []
        if err > POORLY_IDENTIFIABLE * abs(value):
            f.append("poorly_identifiable")
        if (prm.name in NON_NEGATIVE and value < 0) or (prm.name in NONLINEAR and value <= 0):
            f.append("non_physical")
        if _correlated_partners(params, correlation, i):
            f.append("correlated")
        if prm.label in undetermined:
            f.append("undetermined_combination")
        flags.append(tuple(f))
    return Identification(law=JointLaw(kind, p), stderr=stderr, flags=tuple(flags),
                          residual_rms=float(np.sqrt(np.mean(resid**2))),
                          condition_number=float(s[0] / s[-1]), method=method,
                          motion=motion.source, n_samples=n, correlation=correlation,
                          damping_weights=damping_weights, damping_power_stderr=damping_stderr,
                          identifiability=ident, stderr_parts=parts, inertia=estimate)


def _inertia_fit(B: np.ndarray, pj: np.ndarray, phi: np.ndarray, mechanism: Mechanism, fraction,
                 T: np.ndarray, blocks: int = 10):
    """The power balance with the body's inertial factors estimated (``--inertia estimate``).

    The joint power the nominal body gives is ``pj = phi pi(1)``; the true body's is
    ``phi pi(f)``, so ``B theta = pj + phi (pi(f) - pi(1)) + e``. With the prior
    ``f ~ N(1, fraction² I)`` the law and the factors are the MAP estimate
    (:func:`pilotdyn.estimation.inertia.map_fit`), the residual's variance ``sigma²`` from the
    fit's residual over its effective degrees of freedom (two passes, the first from the
    nominal fit). The jackknife refits the linearised problem without each block of samples,
    the prior kept.

    Returns
    -------
    theta : ndarray of shape (n_u,)
    cov_theta : ndarray of shape (n_u, n_u)
        Marginal posterior covariance (the factors integrated out).
    cov_fit : ndarray of shape (n_u, n_u)
        Covariance with the factors held at their estimate.
    resid : ndarray of shape (n,)
        W, ``B theta - pj - phi (pi(f̂) - pi(1))``.
    jack : ndarray of shape (blocks, n_p)
        Delete-one-block estimates of ``p = T theta``.
    estimate : InertiaEstimate
    """
    from .body_uncertainty import BODY_QUANTITIES
    from .inertia import InertiaEstimate, inverse_gram, inertial_combinations, inertial_parameters, map_fit

    pi0 = inertial_parameters(mechanism)
    fraction = np.broadcast_to(np.asarray(fraction, dtype=float), (len(BODY_QUANTITIES),))
    nu = B.shape[1]
    theta0 = np.linalg.lstsq(B, pj, rcond=None)[0]
    r0 = B @ theta0 - pj
    sigma = float(np.sqrt(r0 @ r0 / max(pj.size - nu, 1)))
    for _ in range(2):
        def residual(f, sigma=sigma):
            return B / sigma, (pj + phi @ (inertial_parameters(mechanism, f) - pi0)) / sigma

        theta, f, cov, H, r, its = map_fit(residual, nu, fraction, BODY_QUANTITIES)
        n_eff = float(np.trace(H @ cov @ H.T))
        sigma = sigma * float(np.sqrt(r @ r / max(pj.size - n_eff, 1.0)))
    theta, f, cov, H, r, its = map_fit(lambda x: (B / sigma, (pj + phi @ (inertial_parameters(mechanism, x) - pi0))
                                                  / sigma), nu, fraction, BODY_QUANTITIES)
    Hl, Hf = H[:, :nu], H[:, nu:]
    cov_fit = inverse_gram(Hl)
    Ql = np.linalg.qr(Hl)[0]
    combos = inertial_combinations((Hf - Ql @ (Ql.T @ Hf)) * fraction, fraction, BODY_QUANTITIES, f - 1.0)
    estimate = InertiaEstimate(quantities=BODY_QUANTITIES, factors=f, stderr=np.sqrt(np.diag(cov)[nu:]),
                               prior=combos.prior, combinations=combos, iterations=its)
    # jackknife of the linearised MAP problem (rows of a block removed, the prior kept)
    nb = f.size
    y = H @ np.r_[theta, f] + r                        # the linearised target at the estimate
    prior = np.hstack([np.zeros((nb, nu)), np.eye(nb) / fraction])
    edges = np.linspace(0, y.size, blocks + 1).astype(int)
    jack = []
    for b in range(blocks):
        keep = np.ones(y.size, dtype=bool)
        keep[edges[b]:edges[b + 1]] = False
        lhs = np.vstack([H[keep], prior])
        sc = np.linalg.norm(lhs, axis=0)
        sc[sc == 0] = 1.0
        sol = np.linalg.lstsq(lhs / sc, np.r_[y[keep], np.ones(nb) / fraction], rcond=None)[0] / sc
        jack.append(T @ sol[:nu])
    return theta, cov[:nu, :nu], cov_fit, -r * sigma, np.array(jack), estimate


def law_regressor(kind: str, q: np.ndarray, v: np.ndarray, pj: np.ndarray, T: np.ndarray):
    """The regressor of ``Pi_j`` and the target the least squares fit, for any law.

    A law linear in its parameters gives ``(A, pj, None)`` with ``A`` its power regressor.
    The exponential law's ``theta`` enters nonlinearly: it is found by variable projection
    (for given theta the other unknowns are linear least squares; theta minimises the
    projected residual, :func:`scipy.optimize.least_squares` on ``log theta`` from the best of
    :data:`THETA_STARTS`, within :data:`THETA_BOUNDS`), and the problem is linearised at the
    optimum: ``A`` is the power's Jacobian ``J`` there and the target ``pj - Pi(p̂) + J p̂``,
    whose residual at ``p̂`` is the nonlinear one, so the standard errors, correlations and
    condition number are those of Gauss-Newton at ``p̂``.

    Parameters
    ----------
    kind : str
    q, v : ndarray of shape (n, 6)
        Law coordinates (rad) and rates (rad/s).
    pj : ndarray of shape (n,)
        W, the joint power from the motion.
    T : ndarray of shape (n_p, n_u)
        Parameters ``p = T u`` from the unknowns ``u`` (theta is never mixed with others).

    Returns
    -------
    A : ndarray of shape (n, n_p)
        W per unit parameter.
    target : ndarray of shape (n,)
        W.
    u_hat : ndarray of shape (n_u,) or None
        The unknowns at the optimum (nonlinear laws only).
    """
    params, _ = parameter_layout(kind)
    template = JointLaw(kind, np.ones(len(params)))
    if template.linear_mask.all():
        return template.power_regressor(q, v), pj, None
    from scipy.optimize import least_squares

    idx_theta = np.flatnonzero(~template.linear_mask)
    u_theta = np.flatnonzero(np.abs(T[idx_theta]).sum(axis=0) > 0)
    u_lin = np.setdiff1d(np.arange(T.shape[1]), u_theta)

    def law_at(log_theta):
        values = np.ones(len(params))
        values[idx_theta] = np.exp(log_theta)
        return JointLaw(kind, values)

    def projected(log_theta):
        B = (law_at(log_theta).power_regressor(q, v) @ T)[:, u_lin]
        scale = np.linalg.norm(B, axis=0)
        scale[scale == 0] = 1.0
        sol, *_ = np.linalg.lstsq(B / scale, pj, rcond=None)
        return B @ (sol / scale) - pj, sol / scale

    starts = [np.full(idx_theta.size, np.log(t)) for t in THETA_STARTS]
    best = min(starts, key=lambda x0: float(np.sum(projected(x0)[0] ** 2)))
    lo, hi = np.log(THETA_BOUNDS[0]), np.log(THETA_BOUNDS[1])
    fit = least_squares(lambda x: projected(x)[0], best, bounds=(lo, hi), x_scale=1.0,
                        xtol=1e-12, ftol=1e-14, gtol=1e-14, max_nfev=200 * idx_theta.size)
    u_hat = np.empty(T.shape[1])
    u_hat[u_theta] = np.exp(fit.x)
    u_hat[u_lin] = projected(fit.x)[1]
    law = JointLaw(kind, T @ u_hat)
    J = law.power_jacobian(q, v)
    return J, pj - law.power_regressor(q, v) @ law.values + J @ law.values, u_hat


def _jackknife_estimates(Bs: np.ndarray, y: np.ndarray, scale: np.ndarray, T: np.ndarray,
                         blocks: int) -> np.ndarray:
    """Delete-one-block estimates of the parameters ``p = T theta``, shape (blocks, n_p)."""
    n = Bs.shape[0]
    edges = np.linspace(0, n, blocks + 1).astype(int)
    estimates = []
    for b in range(blocks):
        keep = np.ones(n, dtype=bool)
        keep[edges[b]:edges[b + 1]] = False
        sol, *_ = np.linalg.lstsq(Bs[keep], y[keep], rcond=None)
        estimates.append(T @ (sol / scale))
    return np.array(estimates)


def _jackknife_spread(est: np.ndarray) -> np.ndarray:
    """Jackknife standard error from the delete-one-block estimates (first axis: blocks)."""
    blocks = est.shape[0]
    return np.sqrt((blocks - 1) / blocks * np.sum((est - est.mean(axis=0)) ** 2, axis=0))


def identify_equilibrium_preload(mechanism: Mechanism, motion: Motion, kind: str, gravity: np.ndarray,
                                 trim: float = 1.0, inertia: float | None = None) -> Identification:
    """:func:`identify_power_balance` with ``preload='equilibrium'``.

    The ``-bias`` laws' preload is restricted to :func:`equilibrium_preload_basis` (method
    ``power-balance-equilibrium``); for the other laws this is :func:`identify_power_balance`.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective the motion was reconstructed on.
    motion : Motion
        Joint motion relative to the seat: ``q``, ``v``, ``a`` of shape (n, 8) (rad, rad/s,
        rad/s^2) and ``seat_acceleration`` of shape (n, 3) (m/s^2, world frame), on
        ``time`` (n,) s.
    kind : str
        A law of :data:`pilotdyn.model.laws.LAW_KINDS` (linear, polynomial, exponential, rate-dependent damping).
        The law to identify.
    gravity : ndarray of shape (3,)
        m/s^2, world frame (``(0, 0, -9.80665)`` or zero).
    trim : float
        s, start-up discarded (the excitation's ramp).
    inertia : float, optional
        As for :func:`identify_power_balance`.

    Returns
    -------
    Identification
    """
    return identify_power_balance(mechanism, motion, kind, gravity, trim, preload="equilibrium", inertia=inertia)


METHODS = {"power-balance": identify_power_balance,
           "power-balance-equilibrium": identify_equilibrium_preload}
