"""One joint law from several records (issue 15, item 4): method ``impedance-stack``.

Each record ``r`` (its own posture: lever elevation, hinge position, excitation...) gives its
impedance on ``z = (collective, grip)`` by the projected equations of motion
(:func:`pilotdyn.estimation.impedance.identify_impedance`: two equations per sample,
instrumental variables), with the covariance of ``(K11, K12, K22, R11, R12, R22)``. The law
enters each record's impedance linearly:

    K_z,r = N_rᵀ K N_r + G_r(m0_r) + H_r        R_z,r = N_rᵀ R N_r

``N_r`` the six arm rows of record r's ``dq/dz`` at its ``q0``, ``G_r(m0_r)`` the geometric
stiffness of its preload and ``H_r`` that of gravity (both from the model, no parameter).
The common ``k`` and ``r`` then follow by weighted least squares over the records (weights:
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
from .impedance import identify_impedance, impedance_of_law, seat_acceleration_from_position, tangent_map

__all__ = ["RecordsIdentification", "identify_records", "impedance_design", "law_impedance_rows",
           "PRELOAD_ASSUMPTION", "predicted_stderr", "stack", "cocontraction_design", "COCONTRACTION_LABELS", "INCONSISTENCY_ALPHA", "inconsistency_threshold"]

#: False-alarm probability of the records' consistency test: the stack's chi-square is compared
#: with the (1 - alpha) quantile of the chi-square distribution with its degrees of freedom
#: (6 impedance entries per record minus the common parameters), so records consistent with one
#: law are called inconsistent with probability alpha when their covariances are calibrated
#: (measured false-alarm and detection rates in docs/identifiability.md).
INCONSISTENCY_ALPHA = 0.01


def inconsistency_threshold(dof: int, alpha: float = INCONSISTENCY_ALPHA) -> float:
    """Reduced chi-square above which ``dof`` degrees of freedom call the records inconsistent.

    Parameters
    ----------
    dof : int
        Degrees of freedom of the stack (impedance entries minus common parameters).
    alpha : float
        False-alarm probability.

    Returns
    -------
    float
        ``chi2.ppf(1 - alpha, dof) / dof``; inf for ``dof < 1`` (nothing to test).
    """
    from scipy.stats import chi2

    return float(chi2.ppf(1.0 - alpha, dof) / dof) if dof >= 1 else float("inf")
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


#: Jackknife blocks of each record's impedance covariance (its correlation is the jackknife's:
#: identify_impedance(covariance="jackknife"); 30 blocks of about 1 s on a 30 s record).
IMPEDANCE_BLOCKS = 30
#: Labels of the common co-contraction moments (law coordinates, segment-fixed axes), N m.
COCONTRACTION_LABELS = ("cocontraction shoulder x", "cocontraction shoulder y", "cocontraction shoulder z",
                        "cocontraction elbow z", "cocontraction wrist x", "cocontraction wrist y")


def cocontraction_design(mechanism: Mechanism) -> np.ndarray:
    """How common co-contraction moments enter one record's stiffness.

    A co-contraction ``m_cc`` (N m on the six law coordinates, segment-fixed axes) acts at a
    posture through its self-equilibrated part ``S_r m_cc``
    (:func:`pilotdyn.model.dynamics.self_equilibrated`, the part that leaves ``q0`` a static
    equilibrium), whose geometric stiffness is linear in it.

    Parameters
    ----------
    mechanism : Mechanism
        The arm on the collective (one record's posture).

    Returns
    -------
    ndarray of shape (6, 6)
        Column i: ``(K11, K12, K22, 0, 0, 0)`` per N m of moment i (rad⁻¹); zero damping rows.
    """
    from ..model.dynamics import self_equilibrated

    out = np.zeros((6, N_LAW))
    zero = np.zeros(3)
    for i in range(N_LAW):
        m = self_equilibrated(mechanism, np.eye(N_LAW)[i])
        geo = JointLaw("lvo", np.zeros(len(parameter_layout("lvo")[0]))).with_preload(m)
        K, _, _ = impedance_of_law(mechanism, geo, zero)
        out[:3, i] = K[_TRIU]
    return out


@dataclass(frozen=True)
class RecordsIdentification:
    """A law's stiffnesses and dampings common to several records, each with its own preload.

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
    dof : int
        Degrees of freedom of the stack (impedance entries minus determined parameters).
    chi2_threshold : float
        :func:`inconsistency_threshold` of ``dof``: above it the records are called inconsistent.
    cocontraction : (ndarray (6,), ndarray (6,)) or None
        With ``cocontraction='common'``: the common co-contraction moments and their standard
        errors, N m (inf: undetermined).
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
    dof: int = 0
    chi2_threshold: float = float("inf")
    cocontraction: tuple | None = None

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
            ``error_percent`` of the common parameters.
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
                     "preload_source": ("minimum-norm equilibrium preload (assumed)" if self.cocontraction is None
                                        else "minimum-norm equilibrium preload + the self-equilibrated part of "
                                             "the common co-contraction (estimated)")}
            if imposed is not None and mechanisms is not None:
                entry["impedance"] = imp.to_dict(mechanisms[r], imposed[r], gravity)
            else:
                entry["impedance"] = imp.to_dict()
            records.append(entry)
        out_cc = None
        if self.cocontraction is not None:
            out_cc = {"labels": list(COCONTRACTION_LABELS), "value": self.cocontraction[0].tolist(),
                      "stderr": [float(e) if np.isfinite(e) else None for e in self.cocontraction[1]],
                      "unit": "N m", "meaning": "co-contraction moments common to the records (segment-fixed "
                                                "axes); each record carries their self-equilibrated part"}
        out = {"law": self.kind, "method": self.method, "records": records, "parameters": params,
               "cocontraction": out_cc,
               "reduced_chi2": self.reduced_chi2,
               "condition_number": (self.identifiability.condition_number
                                    if np.isfinite(self.identifiability.condition_number) else None),
               "identifiability": self.identifiability.to_dict(),
               "preload_assumption": (PRELOAD_ASSUMPTION if self.cocontraction is None else
                                      "each record's preload is its minimum-norm equilibrium preload plus the "
                                      "self-equilibrated part of a co-contraction common to the records "
                                      "(estimated)"),
               "records_consistent": bool(self.reduced_chi2 <= self.chi2_threshold or len(self.preloads) < 2),
               "consistency_test": {"dof": self.dof, "alpha": INCONSISTENCY_ALPHA,
                                    "reduced_chi2_threshold": (self.chi2_threshold
                                                               if np.isfinite(self.chi2_threshold) else None),
                                    "meaning": "the records' impedances are called inconsistent with one law when "
                                               "the stack's reduced chi-square exceeds the (1 - alpha) quantile of "
                                               "chi2(dof)/dof"},
               "axes": "segment-fixed: shoulder about the humerus frame (x long axis, z elbow flexion axis; "
                       "Wu et al. 2005 second humerus frame), elbow about its flexion axis, wrist about "
                       "hand-fixed axes (x along the handle, z along the hand)"}
        out["inertia"] = self.inertia.to_dict() if self.inertia is not None else {"mode": "nominal"}
        return out


def stack(designs, impedances, kind: str, extra_labels=()):
    """Weighted least squares of the common law on the records' impedances.

    Parameters
    ----------
    designs : list of (A (6, n_p), known (6,)) or (A, known, extra (6, n_e))
        Per record, :func:`impedance_design`'s first two outputs; ``extra``: columns of further
        unknowns common to the records (the co-contraction moments, :func:`cocontraction_design`).
    impedances : list of (values (6,), covariance (6, 6))
        Per record, ``(K11, K12, K22, R11, R12, R22)`` and its covariance.
    kind : str
        The law.
    extra_labels : list of str, optional
        Labels of the ``extra`` unknowns.

    Returns
    -------
    values, stderr : ndarray of shape (n_k + n_e,)
        Of the stiffnesses and dampings (then the extra unknowns).
    identifiability : Identifiability
    reduced_chi2 : float
    cov : ndarray of shape (n_k, n_k)
    dof : int
        Impedance entries minus the rank of the stack (0: nothing left to test consistency).
    """
    params, _ = parameter_layout(kind)
    keep = np.array([p.name in ("k", "r") for p in params])
    A = np.vstack([np.hstack([d[0][:, keep]] + ([d[2]] if len(d) > 2 else [])) for d in designs])
    y = np.concatenate([v - d[1] for (v, _), d in zip(impedances, designs)])
    L = cholesky(np.linalg.inv(block_diag(*[c for _, c in impedances])))     # W = Lᵀ L
    Aw, yw = L @ A, L @ y
    scale = np.linalg.norm(Aw, axis=0)
    labels = [p.label for p in params if p.name in ("k", "r")] + list(extra_labels)
    if np.any(scale == 0):
        raise PilotdynError(f"parameter {labels[int(np.argmin(scale))]} does not enter the records' impedance")
    U, s, Vt = np.linalg.svd(Aw / scale, full_matrices=True)
    r = int(np.sum(s > 1e-12 * s[0]))
    x = Vt[:r].T @ ((U[:, :r].T @ yw) / s[:r]) / scale                # minimum norm if rank-deficient
    dof = len(yw) - r
    chi2 = float(np.sum((Aw @ x - yw) ** 2)) / max(dof, 1)
    cov = ((Vt[:r].T / s[:r] ** 2) @ Vt[:r]) / np.outer(scale, scale) * max(1.0, chi2)
    if r < len(x):                                                     # directions no record determines
        null = np.any(np.abs(Vt[r:]) > 1e-9, axis=0)
        cov[null, :] = np.inf
        cov[:, null] = np.inf
    ident = analyse_regressor(Aw, yw, x, labels, blocks=0, sigma=float(np.sqrt(max(1.0, chi2))))
    return x, np.sqrt(np.diag(cov)), ident, chi2, cov, dof


def identify_records(mechanisms, motions, kind: str, gravity: np.ndarray, trim: float = 1.0,
                     inertia: float | None = None, seat_positions=None, cocontraction: str = "none",
                     impedance_order: str = "default") -> RecordsIdentification:
    """Identify one law (common ``k``, ``r``) from several records (module docstring).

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
    seat_positions : list of ndarray of shape (n, 3), optional
        m, each record's measured seat position: its second derivative drives the
        instruments of the record's impedance (:func:`pilotdyn.estimation.impedance.seat_acceleration_from_position`),
        so the seat accelerometer's noise, which is in the equations, is not in the instruments
        too. Without it, the accelerometer drives them (biased at high noise).
    impedance_order : {'default', 'first', 'second', 'auto'}
        Of each record's impedance fit (:func:`pilotdyn.estimation.impedance.identify_impedance`).
        ``default``: ``second`` on the exact motion (``motion.source == "truth"``), ``first``
        on a reconstructed one. On noisy records the second-order terms' regressors (products
        of the noisy ``z``, ``ż``) bias the fit (female case: -11 % on the grip stiffness at
        ``high``, -0.8 % at ``low``; first order -0.4 % and -0.2 %); on exact motion of large
        amplitude the first-order model's own error (0.4 % per record on 6 s of
        ``table12-xyz``, 8 % on the stack) is what is left, and the second-order fit removes it.
    cocontraction : {'none', 'common'}
        ``none``: each record's preload is its minimum-norm equilibrium preload
        (:data:`PRELOAD_ASSUMPTION`). ``common``: the records also share co-contraction moments
        ``m_cc`` (six, N m, segment-fixed axes) whose self-equilibrated part at each posture is
        added (:func:`cocontraction_design`) and estimated with ``k`` and ``r``. Each record's
        own co-contraction cannot be determined (4 moments against its 3 stiffness entries,
        which ``k`` enters too); a common one needs records whose stiffness entries outnumber
        the 6 stiffnesses and 6 moments (more than 4 records; with 4 the stiffness part is square
        and nothing is left to test it).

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
    if cocontraction not in ("none", "common"):
        raise PilotdynError(f"cocontraction must be 'none' or 'common', got {cocontraction!r}")
    if impedance_order not in ("default", "first", "second", "auto"):
        raise PilotdynError(f"impedance_order must be default, first, second or auto, got {impedance_order!r}")
    if cocontraction == "common" and inertia is not None:
        raise PilotdynError("a common co-contraction is not estimated together with the inertia (--inertia estimate)")
    if seat_positions is not None and len(seat_positions) != len(motions):
        raise PilotdynError("give one seat position per record")
    impedances, designs, preloads, phis = [], [], [], []
    for r, (mech, motion) in enumerate(zip(mechanisms, motions)):
        extra = forces = None
        if inertia is not None:
            from .inertia import inertial_parameters, reduced_inertia_regressor

            keep = motion.time >= motion.time[0] + trim
            extra = reduced_inertia_regressor(mech, motion.q[keep], motion.v[keep], motion.a[keep],
                                              motion.seat_acceleration[keep])
            forces = (extra @ inertial_parameters(mech)).T                # the projected forces, (n, 2)
        inst = None
        if seat_positions is not None:
            pos = np.asarray(seat_positions[r], dtype=float)
            if pos.shape != (motion.time.size, 3):
                raise PilotdynError(f"record {r + 1}: the seat position has shape {pos.shape}, the motion "
                                    f"{motion.time.size} samples")
            inst = seat_acceleration_from_position(motion.time, pos)
        order = impedance_order
        if order == "default":
            order = "second" if getattr(motion, "source", "") == "truth" else "first"
        imp = identify_impedance(mech, motion, trim=trim, extra=extra, forces=forces, order=order,
                                 instrument_input=inst, blocks=IMPEDANCE_BLOCKS, covariance="jackknife")
        A, known, m0 = impedance_design(mech, kind, gravity)
        impedances.append(imp)
        designs.append((A, known, cocontraction_design(mech)) if cocontraction == "common" else (A, known))
        preloads.append(m0)
    obs = [(np.r_[imp.stiffness[_TRIU], imp.damping[_TRIU]], imp.covariance) for imp in impedances]
    estimate = parts = None
    if inertia is None:
        x, se, ident, chi2, _, dof = stack(designs, obs, kind,
                                           COCONTRACTION_LABELS if cocontraction == "common" else ())
    else:
        x, se, ident, chi2, estimate, se_fit, preloads = stack_inertia(
            mechanisms, kind, gravity, obs, [imp.response for imp in impedances], inertia)
        parts = {"fit": se_fit, "model": np.sqrt(np.clip(se**2 - se_fit**2, 0.0, None))}
        dof = 6 * len(obs) - x.size                   # the factors' share of the fit not counted
    threshold = inconsistency_threshold(dof)
    params = tuple(p for p in parameter_layout(kind)[0] if p.name in ("k", "r"))
    cc = None
    if cocontraction == "common":
        from ..model.dynamics import self_equilibrated

        m_cc, se_cc = x[len(params):], se[len(params):]
        x, se = x[:len(params)], se[:len(params)]
        cc = (m_cc, se_cc)
        preloads = [m0 + self_equilibrated(mech, m_cc) for m0, mech in zip(preloads, mechanisms)]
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
        if p.name == "k" and chi2 > threshold and len(motions) > 1:
            # the records disagree beyond their errors: a co-contraction unlike the minimum-norm
            # preload (a geometric stiffness taken for k), or a law that changes with posture
            f.append("records_inconsistent")
        flags.append(tuple(f))
    return RecordsIdentification(kind=kind, parameters=params, values=x, stderr=se, flags=tuple(flags),
                                 preloads=tuple(preloads), impedances=tuple(impedances),
                                 identifiability=ident, reduced_chi2=chi2, inertia=estimate, stderr_parts=parts,
                                 dof=dof, chi2_threshold=threshold, cocontraction=cc)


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
    """Standard errors of the common law predicted from each record's impedance covariance.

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

