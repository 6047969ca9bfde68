"""One joint law from several records (issue 15, item 4): method ``impedance-stack``.

Each record ``r`` (its own posture: lever elevation, hinge position, excitation...) gives its
impedance on ``z = (collective, grip)`` by the projected equations of motion
(:func:`pilotdyn.estimation.impedance.identify_impedance`: two equations per sample,
instrumental variables), with the covariance of ``(K11, K12, K22, R11, R12, R22)``. The law
enters each record's impedance linearly:

    K_z,r = N_rᵀ K N_r + G_r(m0_r) + H_r        R_z,r = N_rᵀ R N_r

``N_r`` the six arm rows of record r's ``dq/dz`` at its ``q0``, ``G_r(m0_r)`` the geometric
stiffness of its preload and ``H_r`` that of gravity (both from the model, no parameter).
The shared ``k`` and ``r`` then follow by weighted least squares over the records (weights:
the inverse of each record's impedance covariance), a minimum-distance estimator; standard
errors from that fit, scaled up by the square root of its reduced chi-square when it
exceeds 1 (model error that the per-record covariances do not carry).

The law's axes are segment-fixed (docs/identifiability.md "Axes"): shoulder about the
humerus frame (long axis, elbow flexion axis; Wu et al. 2005's second humerus frame),
elbow about its flexion axis, wrist about hand-fixed axes (the grip frame). So the same
``k``, ``r`` describe the same joint at every posture, and each record keeps its own
preload.

**Assumption on the preload.** ``m0_r`` is each record's minimum-norm equilibrium preload
(:func:`pilotdyn.model.dynamics.equilibrium_preload`): the two combinations that hold the
posture are fixed by statics (which the record's fitted static term confirms), the four
self-equilibrated ones (co-contraction) are taken as zero. A co-contraction is a geometric
stiffness ``G_r(m0_cc)`` that this estimator attributes to the joints' ``k`` (it cannot be
told apart from one record's impedance: 3 numbers against 4 unknown moments); the result
says so (``preload_assumption``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag, cholesky

from ..errors import PilotdynError
from ..model.dynamics import equilibrium_preload, gravity_on
from ..model.laws import JointLaw, parameter_layout
from ..model.mechanism import N_LAW, Mechanism
from .identifiability import Identifiability, analyse_regressor
from .identification import POORLY_IDENTIFIABLE
from .impedance import identify_impedance, impedance_of_law, tangent_map

__all__ = ["RecordsIdentification", "identify_records", "impedance_design", "law_impedance_rows",
           "PRELOAD_ASSUMPTION", "predicted_stderr", "stack", "INCONSISTENT_CHI2"]

#: Reduced chi-square of the stack above which the records are called inconsistent with one law
#: and the stiffnesses flagged ``records_inconsistent`` (measured on the female case, 4 records,
#: ``low``: 1.2-3.4 without co-contraction, 7.8-30 with 3 N m of it; exact motion 5.5 without; docs/identifiability.md).
INCONSISTENT_CHI2 = 6.0
PRELOAD_ASSUMPTION = ("each record's preload is its minimum-norm equilibrium preload: a co-contraction "
                      "(self-equilibrated preload) acts as a geometric stiffness that is taken for joint stiffness")
_TRIU = np.triu_indices(2)


def law_impedance_rows(mechanism: Mechanism, kind: str) -> np.ndarray:
    """How each stiffness (or damping) of a law enters the reduced matrix at ``q0``.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (one record's posture).
    kind : str
        A linear law (``lvi``, ``lvo`` with or without ``-bias``).

    Returns
    -------
    ndarray of shape (3, n_p)
        Column i: ``(M11, M12, M22)`` of ``N_rᵀ S_i N_r``, ``S_i`` the selection of parameter
        i's coordinates (zero for preloads); dimensionless (rad/rad squared).
    """
    params, sel = parameter_layout(kind)
    N = tangent_map(mechanism, mechanism.q0())[:N_LAW]
    out = np.zeros((3, len(params)))
    for i, (p, row) in enumerate(zip(params, sel)):
        if p.name in ("k", "r"):
            M = (N * row[:, None]).T @ N
            out[:, i] = M[_TRIU]
    return out


def impedance_design(mechanism: Mechanism, kind: str, gravity: np.ndarray):
    """One record's linear map from the law to its impedance, and its known part.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (one record's posture).
    kind : str
        A linear law.
    gravity : ndarray of shape (3,)
        m/s^2, world frame.

    Returns
    -------
    A : ndarray of shape (6, n_p)
        ``(K11, K12, K22, R11, R12, R22) = A p + known`` (rows 0-2 the stiffness columns,
        3-5 the damping columns).
    known : ndarray of shape (6,)
        N m/rad: the geometric stiffness of the minimum-norm equilibrium preload and of
        gravity (zero damping).
    preload : ndarray of shape (6,)
        N m, that preload.
    """
    params, _ = parameter_layout(kind)
    rows = law_impedance_rows(mechanism, kind)
    A = np.zeros((6, len(params)))
    is_k = np.array([p.name == "k" for p in params])
    is_r = np.array([p.name == "r" for p in params])
    A[:3, is_k] = rows[:, is_k]
    A[3:, is_r] = rows[:, is_r]
    m0 = equilibrium_preload(mechanism, gravity) if gravity_on(gravity) else np.zeros(N_LAW)
    base = kind.removesuffix("-bias")
    geo = JointLaw(base, np.zeros(len(parameter_layout(base)[0]))).with_preload(m0)
    Kg, _, _ = impedance_of_law(mechanism, geo, gravity)
    return A, np.r_[Kg[_TRIU], np.zeros(3)], m0


@dataclass(frozen=True)
class RecordsIdentification:
    """A law's stiffnesses and dampings shared by several records, each with its own preload.

    Attributes
    ----------
    kind : str
        The law asked for.
    parameters : tuple of Parameter
        Its stiffnesses and dampings (the preloads are per record).
    values, stderr : ndarray of shape (n_k,)
        SI.
    flags : tuple of tuple of str
    preloads : tuple of ndarray of shape (6,)
        N m per record (:data:`PRELOAD_ASSUMPTION`).
    impedances : tuple of Impedance
        Each record's.
    identifiability : Identifiability
        Of the stacked, whitened regressor.
    reduced_chi2 : float
        Of the stacked fit (about 1 when the records agree within their covariances).
    method : str
    inertia : InertiaEstimate, optional
        With ``inertia`` given to :func:`identify_records`: the body's inertial factors
        estimated with the law (:mod:`pilotdyn.estimation.inertia`); ``stderr`` is then the
        law's marginal posterior standard error.
    stderr_parts : dict, optional
        ``{"fit": ..., "model": ...}`` with the inertia estimated: the standard errors with the
        factors held at their estimate, and the part the factors' uncertainty adds in
        quadrature.
    """

    kind: str
    parameters: tuple
    values: np.ndarray
    stderr: np.ndarray
    flags: tuple
    preloads: tuple
    impedances: tuple
    identifiability: Identifiability
    reduced_chi2: float
    method: str = "impedance-stack"
    inertia: object = None
    stderr_parts: dict | None = None

    def law(self, record: int = 0) -> JointLaw:
        """The identified law with record ``record``'s preload (kind ``*-bias``)."""
        base = self.kind.removesuffix("-bias")
        return JointLaw(base, self.values).with_preload(self.preloads[record])

    def to_dict(self, names=None, imposed=None, mechanisms=None, gravity=None) -> dict:
        """RESULT.json of a multi-record identification.

        Parameters
        ----------
        names : list of str, optional
            The records' files.
        imposed : list of JointLaw or None, optional
            Each record's imposed law (truth); the first gives ``imposed`` and
            ``error_percent`` of the shared parameters.
        mechanisms : list of Mechanism, optional
            With ``imposed``: each record's impedance is compared with its imposed one.
        gravity : ndarray of shape (3,), optional
            m/s^2.

        Returns
        -------
        dict
        """
        params = []
        ref = imposed[0] if imposed else None
        for i, p in enumerate(self.parameters):
            e = {"joint": p.joint, "coordinate": p.coordinate, "name": p.name, "unit": p.unit,
                 "value": float(self.values[i]),
                 "stderr": float(self.stderr[i]) if np.isfinite(self.stderr[i]) else None,   # None: undetermined
                 "flags": list(self.flags[i])}
            for part, se in (self.stderr_parts or {}).items():
                e[f"stderr_{part}"] = float(se[i])
            if ref is not None:
                v = ref.parameter_value(p)
                if v is not None:
                    e["imposed"] = v
                    e["error_percent"] = 100.0 * (e["value"] - v) / v if v != 0 else None
            params.append(e)
        records = []
        for r, (m0, imp) in enumerate(zip(self.preloads, self.impedances)):
            entry = {"file": names[r] if names else None, "preload": m0.tolist(),
                     "preload_source": "minimum-norm equilibrium preload (assumed)"}
            if imposed is not None and mechanisms is not None:
                entry["impedance"] = imp.to_dict(mechanisms[r], imposed[r], gravity)
            else:
                entry["impedance"] = imp.to_dict()
            records.append(entry)
        out = {"law": self.kind, "method": self.method, "records": records, "parameters": params,
                "reduced_chi2": self.reduced_chi2,
                "condition_number": (self.identifiability.condition_number
                                     if np.isfinite(self.identifiability.condition_number) else None),
                "identifiability": self.identifiability.to_dict(),
                "preload_assumption": PRELOAD_ASSUMPTION,
                "records_consistent": bool(self.reduced_chi2 <= INCONSISTENT_CHI2 or len(self.preloads) < 2),
                "axes": "segment-fixed: shoulder about the humerus frame (x long axis, z elbow flexion axis; "
                        "Wu et al. 2005 second humerus frame), elbow about its flexion axis, wrist about "
                        "hand-fixed axes (x along the handle, z along the hand)"}
        out["inertia"] = self.inertia.to_dict() if self.inertia is not None else {"mode": "nominal"}
        return out


def stack(designs, impedances, kind: str):
    """Weighted least squares of the shared law on the records' impedances.

    Parameters
    ----------
    designs : list of (A (6, n_p), known (6,))
        Per record, :func:`impedance_design`'s first two outputs.
    impedances : list of (values (6,), covariance (6, 6))
        Per record, ``(K11, K12, K22, R11, R12, R22)`` and its covariance.
    kind : str
        The law.

    Returns
    -------
    values, stderr : ndarray of shape (n_k,)
        Of the stiffnesses and dampings.
    identifiability : Identifiability
    reduced_chi2 : float
    cov : ndarray of shape (n_k, n_k)
    """
    params, _ = parameter_layout(kind)
    keep = np.array([p.name in ("k", "r") for p in params])
    A = np.vstack([d[0][:, keep] for d in designs])
    y = np.concatenate([v - d[1] for (v, _), d in zip(impedances, designs)])
    L = cholesky(np.linalg.inv(block_diag(*[c for _, c in impedances])))     # W = Lᵀ L
    Aw, yw = L @ A, L @ y
    scale = np.linalg.norm(Aw, axis=0)
    if np.any(scale == 0):
        raise PilotdynError(f"parameter {[p for p in params if p.name in ('k', 'r')][int(np.argmin(scale))].label} "
                            f"does not enter the records' impedance")
    U, s, Vt = np.linalg.svd(Aw / scale, full_matrices=True)
    r = int(np.sum(s > 1e-12 * s[0]))
    x = Vt[:r].T @ ((U[:, :r].T @ yw) / s[:r]) / scale                # minimum norm if rank-deficient
    dof = max(len(yw) - len(x), 1)
    chi2 = float(np.sum((Aw @ x - yw) ** 2)) / dof
    cov = ((Vt[:r].T / s[:r] ** 2) @ Vt[:r]) / np.outer(scale, scale) * max(1.0, chi2)
    if r < len(x):                                                     # directions no record determines
        null = np.any(np.abs(Vt[r:]) > 1e-9, axis=0)
        cov[null, :] = np.inf
        cov[:, null] = np.inf
    labels = [p.label for p in params if p.name in ("k", "r")]
    ident = analyse_regressor(Aw, yw, x, labels, blocks=0, sigma=float(np.sqrt(max(1.0, chi2))))
    return x, np.sqrt(np.diag(cov)), ident, chi2, cov


def identify_records(mechanisms, motions, kind: str, gravity: np.ndarray, trim: float = 1.0,
                     inertia: float | None = None) -> RecordsIdentification:
    """Identify one law (shared ``k``, ``r``) from several records (module docstring).

    Parameters
    ----------
    mechanisms : list of Mechanism
        Each record's arm on the collective (its own posture).
    motions : list of Motion
        Each record's motion (``q``, ``v``, ``a`` (n, 8) rad, rad/s, rad/s^2; seat
        acceleration (n, 3) m/s^2 world).
    kind : {'lvi', 'lvi-bias', 'lvo', 'lvo-bias'}
        The law; with ``-bias`` each record gets its own preload (:data:`PRELOAD_ASSUMPTION`).
    gravity : ndarray of shape (3,)
        m/s^2, world frame.
    trim : float
        s, start-up discarded in each record.
    inertia : float or ndarray of shape (10,), optional
        ``--inertia estimate``: the prior relative standard deviation of the body's inertial
        factors (``--body-uncertainty``, ``--collective-uncertainty``), estimated with the law (:func:`stack_inertia`);
        None: the body model as given.

    Returns
    -------
    RecordsIdentification

    Raises
    ------
    PilotdynError
        For a nonlinear law, or when the records and motions do not pair up.
    """
    if kind.removesuffix("-bias") not in ("lvi", "lvo"):
        raise PilotdynError(f"several records are combined for the linear laws lvi, lvo (with or without -bias), "
                            f"not {kind}")
    if len(mechanisms) != len(motions) or not motions:
        raise PilotdynError("give one motion per record")
    impedances, designs, preloads, phis = [], [], [], []
    for mech, motion in zip(mechanisms, motions):
        extra = forces = None
        if inertia is not None:
            from .inertia import inertial_parameters, reduced_inertia_regressor

            keep = motion.time >= motion.time[0] + trim
            extra = reduced_inertia_regressor(mech, motion.q[keep], motion.v[keep], motion.a[keep],
                                              motion.seat_acceleration[keep])
            forces = (extra @ inertial_parameters(mech)).T                # the projected forces, (n, 2)
        imp = identify_impedance(mech, motion, trim=trim, extra=extra, forces=forces)
        A, known, m0 = impedance_design(mech, kind, gravity)
        impedances.append(imp)
        designs.append((A, known))
        preloads.append(m0)
    obs = [(np.r_[imp.stiffness[_TRIU], imp.damping[_TRIU]], imp.covariance) for imp in impedances]
    estimate = parts = None
    if inertia is None:
        x, se, ident, chi2, _ = stack(designs, obs, kind)
    else:
        x, se, ident, chi2, estimate, se_fit, preloads = stack_inertia(
            mechanisms, kind, gravity, obs, [imp.response for imp in impedances], inertia)
        parts = {"fit": se_fit, "model": np.sqrt(np.clip(se**2 - se_fit**2, 0.0, None))}
    params = tuple(p for p in parameter_layout(kind)[0] if p.name in ("k", "r"))
    undetermined = ident.flagged()
    flags = []
    for p, v, e in zip(params, x, se):
        f = []
        if not e <= POORLY_IDENTIFIABLE * abs(v):                   # inf: no record determines it
            f.append("poorly_identifiable")
        if v < 0:
            f.append("non_physical")
        if p.label in undetermined:
            f.append("undetermined_combination")
        if p.name == "k" and chi2 > INCONSISTENT_CHI2 and len(motions) > 1:
            # the records disagree beyond their errors: a co-contraction unlike the minimum-norm
            # preload (a geometric stiffness taken for k), or a law that changes with posture
            f.append("records_inconsistent")
        flags.append(tuple(f))
    return RecordsIdentification(kind=kind, parameters=params, values=x, stderr=se, flags=tuple(flags),
                                 preloads=tuple(preloads), impedances=tuple(impedances),
                                 identifiability=ident, reduced_chi2=chi2, inertia=estimate, stderr_parts=parts)


def stack_inertia(mechanisms, kind: str, gravity: np.ndarray, impedances, responses, fraction):
    """The stack of :func:`stack` with the body's inertial factors estimated (``--inertia estimate``).

    Record r's impedance, fitted to the forces the nominal body model gives, is
    ``y_r = A_r p + known_r(f) - G_r (pi(f) - pi(1)) + e_r``: the law's map, the geometric
    stiffness of gravity and of the equilibrium preload of the body with factors ``f``, minus
    what the forces' inertial error puts into the fit (``G_r`` the impedance's ``response``
    to the inertial regressor). With the prior ``f ~ N(1, fraction² I)`` the law and the
    factors are the MAP estimate (:func:`pilotdyn.estimation.inertia.map_fit`); when the
    reduced chi-square (effective degrees of freedom) exceeds 1, the records' covariances are
    scaled by it and the fit repeated.

    Parameters
    ----------
    mechanisms : list of Mechanism
        The records' postures, nominal body.
    kind : str
        A linear law.
    gravity : ndarray of shape (3,)
        m/s^2, world frame.
    impedances : list of (values (6,), covariance (6, 6))
        Per record, as for :func:`stack`.
    responses : list of ndarray of shape (6, 10 * n_joints)
        Per record, :attr:`pilotdyn.estimation.impedance.Impedance.response` to the inertial regressor.
    fraction : float or ndarray of shape (10,)
        Prior relative standard deviation of every factor (or of each).

    Returns
    -------
    values, stderr : ndarray of shape (n_k,)
        The law's stiffnesses and dampings and their marginal posterior standard errors.
    identifiability : Identifiability
        Of the whitened law columns (as :func:`stack`).
    reduced_chi2 : float
    estimate : InertiaEstimate
    stderr_fit : ndarray of shape (n_k,)
        The law's standard errors with the factors held at their estimate.
    preloads : list of ndarray of shape (6,)
        N m, each record's minimum-norm equilibrium preload with the estimated body.
    """
    from .body_uncertainty import BODY_QUANTITIES, perturbed_mechanism
    from .inertia import InertiaEstimate, inertial_combinations, inertial_parameters, inverse_gram, map_fit

    params, _ = parameter_layout(kind)
    keep = np.array([p.name in ("k", "r") for p in params])
    q = BODY_QUANTITIES
    fraction = np.broadcast_to(np.asarray(fraction, dtype=float), (len(q),))
    pi0 = [inertial_parameters(m) for m in mechanisms]
    A = np.vstack([impedance_design(m, kind, gravity)[0][:, keep] for m in mechanisms])
    y = np.concatenate([v for v, _ in impedances])
    covs = [c for _, c in impedances]

    def solve(inflate):
        L = cholesky(np.linalg.inv(block_diag(*covs) * inflate))             # W = Lᵀ L

        def residual(f):
            parts = []
            for m, p0, G in zip(mechanisms, pi0, responses):
                pert = perturbed_mechanism(m, dict(zip(q, f)))
                known = impedance_design(pert, kind, gravity)[1]
                parts.append(known - G @ (inertial_parameters(m, f) - p0))
            return L @ A, L @ (y - np.concatenate(parts))

        return L, map_fit(residual, int(keep.sum()), fraction, q)

    def chi2_of(H, r, cov):
        # effective parameters: the law's, plus the factors' share the data determine
        n_eff = float(np.trace(H @ cov @ H.T))
        return float(r @ r) / max(r.size - n_eff, 1.0)

    L, (x, f, cov, H, r, its) = solve(1.0)
    chi2 = chi2_of(H, r, cov)
    if chi2 > 1.0:                                    # model error the covariances do not carry
        L, (x, f, cov, H, r, its) = solve(chi2)
    nk = x.size
    se = np.sqrt(np.diag(cov)[:nk])
    Hl, Hf = H[:, :nk], H[:, nk:]
    se_fit = np.sqrt(np.diag(inverse_gram(Hl)))
    # prior-scaled regressor of the factors, the law projected out
    Ql = np.linalg.qr(Hl)[0]
    Wf = (Hf - Ql @ (Ql.T @ Hf)) * fraction
    combos = inertial_combinations(Wf, fraction, q, f - 1.0)
    estimate = InertiaEstimate(quantities=q, factors=f, stderr=np.sqrt(np.diag(cov)[nk:]), prior=combos.prior,
                               combinations=combos, iterations=its)
    labels = [p.label for p in params if p.name in ("k", "r")]
    ident = analyse_regressor(Hl, L @ y, x, labels, blocks=0, sigma=1.0)
    est_mechs = [perturbed_mechanism(m, dict(zip(q, f))) for m in mechanisms]
    preloads = [equilibrium_preload(m, gravity) if np.any(gravity != 0) else np.zeros(N_LAW) for m in est_mechs]
    return x, se, ident, chi2, estimate, se_fit, preloads


def predicted_stderr(mechanisms, impedance_covariances, kind: str, gravity: np.ndarray) -> np.ndarray:
    """Standard errors of the shared law predicted from each record's impedance covariance.

    Parameters
    ----------
    mechanisms : list of Mechanism
        The records' postures.
    impedance_covariances : list of ndarray of shape (6, 6)
        Predicted covariance of each record's ``(K11, K12, K22, R11, R12, R22)``.
    kind : str
        The law.
    gravity : ndarray of shape (3,)
        m/s^2.

    Returns
    -------
    ndarray of shape (n_k,)
        SI, per stiffness and damping.
    """
    params, _ = parameter_layout(kind)
    keep = np.array([p.name in ("k", "r") for p in params])
    A = np.vstack([impedance_design(m, kind, gravity)[0][:, keep] for m in mechanisms])
    W = np.linalg.inv(block_diag(*impedance_covariances))
    return np.sqrt(np.diag(np.linalg.pinv(A.T @ W @ A)))

