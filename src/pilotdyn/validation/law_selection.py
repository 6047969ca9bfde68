"""Which law? Comparing candidate joint laws on one or more records (``docs/laws.md``).

Every candidate law is fitted by the power balance (Eq. 19) on the records' joint power and
scored by criteria that do not reward size alone:

* **blocked cross-validation** (``folds`` contiguous blocks per record): the law fitted
  without a block predicts that block's joint power (``cv_power``: RMS of the held-out
  residual over the RMS of ``Pi_j``) and, re-simulated over the whole record with the
  measured seat motion, that block's collective rotation (``cv_collective_fit``: the
  validation's fit, % , on the held-out block, mean over blocks);
* **information criteria** on the full fit, with the effective number of independent
  samples ``n_eff = n / tau`` (``tau`` the integrated autocorrelation time of the reference
  residual, common to every candidate): ``AIC = 2 p + n_eff ln(RSS/n)``,
  ``BIC = p ln(n_eff) + n_eff ln(RSS/n)``;
* **identifiability**: singular values of the column-scaled regressor (the Gauss-Newton
  Jacobian for the exponential law) and, per parameter, the standard error; a parameter
  whose standard error exceeds its value (:data:`UNDETERMINED`) is *undeterminable* and its
  candidate cannot win;
* **residual tests**: Ljung-Box whiteness of the power residual (:data:`LJUNG_BOX_LAGS`
  lags) and its correlation with the power of each motion shape ``phi(q_c, q̇_c) q̇_c``,
  ``phi`` in ``q, q̇, |q̇| q̇, q², q³`` (:data:`MOTION_FEATURES`).

**Does a candidate fit at all?** An absolute criterion, so that a record made with a law
outside the candidates is reported as fitted by none: the *reference* model, a generic
per-coordinate law in the span of :data:`REFERENCE_TERMS` (polynomial in ``q`` to third
order, odd in ``q̇`` with Coulomb, quadratic and cubic terms, 48 parameters), is
cross-validated on the same blocks; its held-out error is what the motion cannot explain,
the record's noise level. A candidate *fits* when its held-out power error is within
:data:`LACK_OF_FIT` of the reference's (``lack_of_fit = cv_rms / cv_rms_reference``) and
its residual correlates with no motion feature beyond ``3.3 / sqrt(n_eff)`` (p = 0.001)
more than the reference residual does, and its re-simulation does not diverge.

**Winner**: among the candidates that fit and have no undeterminable parameter, the lowest
BIC; none when no candidate fits. How sure: ``delta_bic`` to the runner-up that fits, read on
Kass and Raftery's (1995) scale (``> 10`` very strong, 6-10 strong, 2-6 positive, else weak),
and whether the held-out power error ranks the same candidate first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import check_gravity
from ..errors import PilotdynError
from ..estimation.identification import (
    POORLY_IDENTIFIABLE,
    equilibrium_preload_basis,
    law_regressor,
)
from ..estimation.power_balance import joint_power
from ..estimation.reconstruction import Motion
from ..model.dynamics import gravity_on
from ..model.laws import LAW_KINDS, NON_NEGATIVE, JointLaw, kind_of, law_family, parameter_layout
from ..model.mechanism import N_LAW, Mechanism
from ..simulation.experiment import Experiment, measured_seat_motion, simulate
from .subspace import fit_percent

__all__ = ["Record", "CandidateScore", "LawComparison", "compare_laws", "default_candidates",
           "LACK_OF_FIT", "UNDETERMINED", "MOTION_FEATURES", "REFERENCE_TERMS", "LJUNG_BOX_LAGS",
           "evidence_words"]

#: a candidate fits when the reference model predicts at most this fraction of its held-out residual
LACK_OF_FIT = 0.35
#: terms that may be indistinguishable from zero in a candidate that wins (BIC judges them)
HIGHER_ORDER = ("m0", "k2", "k3", "r2")
#: held-out power error (relative to RMS Pi_j) below which a candidate fits whatever its
#: residual's structure: the numerical precision of a noise-free reconstruction (1e-13)
PRECISION = 1e-8
#: a parameter whose standard error exceeds this fraction of its value is undeterminable
UNDETERMINED = 1.0
LJUNG_BOX_LAGS = 20
#: moment shapes whose power the residual is tested against
MOTION_FEATURES = ("q", "qdot", "|qdot|qdot", "q^2", "q^3")
#: moment terms of the reference (generic per-coordinate) law
REFERENCE_TERMS = ("1", "q", "q^2", "q^3", "qdot", "|qdot|qdot", "qdot^3", "sign(qdot)")
#: |correlation| threshold multiplier: 3.3 / sqrt(n_eff) is p = 0.001 two-sided
CORRELATION_Z = 3.3
#: singular values of the column-scaled reference regressor kept (relative to the largest)
REFERENCE_RCOND = 1e-10


def _shape(name: str, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return {"1": np.ones_like(q), "q": q, "q^2": q * q, "q^3": q**3, "qdot": v,
            "|qdot|qdot": np.abs(v) * v, "qdot^3": v**3, "sign(qdot)": np.sign(v)}[name]


@dataclass(frozen=True)
class Record:
    """One record's joint motion and power balance, ready for fitting.

    Attributes
    ----------
    name : str
        Where it came from (file name).
    mechanism : Mechanism
    experiment : Experiment
    q, v : ndarray of shape (n, 6)
        Law coordinates (rad) and rates (rad/s) after the start-up.
    power : ndarray of shape (n,)
        W, ``Pi_j`` from the motion (Eq. 17).
    keep : ndarray of shape (n_record,)
        bool, the samples of the record used (after the start-up ``trim``).
    gravity : ndarray of shape (3,)
        m/s^2, world frame.
    """

    name: str
    mechanism: Mechanism
    experiment: Experiment
    q: np.ndarray
    v: np.ndarray
    power: np.ndarray
    keep: np.ndarray
    gravity: np.ndarray


def make_record(name: str, mechanism: Mechanism, experiment: Experiment, motion: Motion,
                gravity: np.ndarray, trim: float = 1.0) -> Record:
    """The :class:`Record` of a reconstructed motion.

    Parameters
    ----------
    name : str
    mechanism : Mechanism
        The arm on the collective the motion was reconstructed on.
    experiment : Experiment
        Its measured seat motion drives the re-simulations.
    motion : Motion
        Joint motion (rad, rad/s, rad/s^2), shape (n, 8) each, on the experiment's times.
    gravity : ndarray of shape (3,)
        m/s^2, world.
    trim : float
        s, start-up left out.

    Returns
    -------
    Record
    """
    keep = motion.time >= motion.time[0] + trim
    pj = joint_power(mechanism, motion.q[keep], motion.v[keep], motion.a[keep],
                     motion.seat_acceleration[keep], gravity)
    return Record(name=name, mechanism=mechanism, experiment=experiment, q=motion.q[keep, :N_LAW],
                  v=motion.v[keep, :N_LAW], power=pj, keep=keep, gravity=check_gravity(gravity))


def default_candidates(gravity: np.ndarray) -> tuple[str, ...]:
    """Every family, isotropic and orthotropic; with preload under gravity.

    Parameters
    ----------
    gravity : ndarray of shape (3,)
        m/s^2, world frame; a non-zero vector asks for the ``-bias`` kinds.

    Returns
    -------
    tuple of str
        E.g. ``('lvi-bias', 'lvo-bias', 'cubic-bias', 'cubic-ortho-bias', ...)``.
    """
    with_preload = gravity_on(gravity)
    return tuple(kind_of(f, iso, with_preload) for f in ("lv", "cubic", "exp", "drag") for iso in (True, False))


@dataclass(frozen=True)
class CandidateScore:
    """The scores of one candidate law (see the module docstring for each criterion)."""

    kind: str
    law: JointLaw | None
    n_parameters: int
    residual_rms: float
    cv_power: float
    lack_of_fit: float
    cv_collective_fit: float | None
    aic: float
    bic: float
    singular_values: np.ndarray
    stderr: np.ndarray
    undeterminable: tuple[str, ...]
    poorly_identifiable: tuple[str, ...]
    ljung_box: float
    ljung_box_p: float
    motion_correlation: dict
    fits: bool
    reasons: tuple[str, ...]
    linearised_stiffness: np.ndarray
    linearised_damping: np.ndarray
    versus_truth: dict | None = None

    @property
    def family(self) -> str:
        return law_family(self.kind)

    def to_dict(self) -> dict:
        params = parameter_layout(self.kind)[0]
        out = {"law": self.kind, "family": self.family, "n_parameters": self.n_parameters,
               "fits": self.fits, "reasons": list(self.reasons),
               "residual_rms_W": self.residual_rms, "cv_power_relative": self.cv_power,
               "lack_of_fit": self.lack_of_fit, "cv_collective_fit_percent": self.cv_collective_fit,
               "aic": self.aic, "bic": self.bic,
               "identifiability": {"singular_values": [float(s) for s in self.singular_values],
                                   "condition_number": float(self.singular_values[0] / self.singular_values[-1])
                                   if self.singular_values.size and self.singular_values[-1] > 0 else None,
                                   "undeterminable": list(self.undeterminable),
                                   "poorly_identifiable": list(self.poorly_identifiable)},
               "ljung_box": {"statistic": self.ljung_box, "p_value": self.ljung_box_p, "lags": LJUNG_BOX_LAGS},
               "motion_correlation": self.motion_correlation,
               "linearised_stiffness_N_m_per_rad": [float(x) for x in self.linearised_stiffness],
               "linearised_damping_N_m_s_per_rad": [float(x) for x in self.linearised_damping]}
        if self.versus_truth is not None:
            out["versus_truth"] = self.versus_truth
        if self.law is not None:
            out["parameters"] = [{"label": p.label, "unit": p.unit, "value": float(v), "stderr": float(e)}
                                 for p, v, e in zip(params, self.law.values, self.stderr)]
        return out


@dataclass(frozen=True)
class LawComparison:
    """The outcome of :func:`compare_laws`.

    Attributes
    ----------
    candidates : tuple of CandidateScore
        Ranked: the candidates that fit by BIC, then the others by held-out power error.
    winner : str or None
        A law kind, or None when no candidate fits.
    confidence : str
        ``very strong``, ``strong``, ``positive``, ``weak`` or ``none``.
    summary : str
        The choice and how sure it is, in words.
    reference_cv_power : float
        Held-out power error of the reference model (relative to RMS ``Pi_j``).
    n_samples, n_effective : int, float
    records : tuple of str
    folds : int
    """

    candidates: tuple
    winner: str | None
    confidence: str
    summary: str
    reference_cv_power: float
    n_samples: int
    n_effective: float
    records: tuple
    folds: int
    delta_bic: float | None = None
    reference_motion_correlation: dict = field(default_factory=dict)

    def score(self, kind: str) -> CandidateScore:
        """The candidate ``kind``'s scores."""
        for c in self.candidates:
            if c.kind == kind:
                return c
        raise KeyError(kind)

    def to_dict(self) -> dict:
        """``comparison.json``."""
        return {"winner": self.winner, "confidence": self.confidence, "summary": self.summary,
                "delta_bic": self.delta_bic, "records": list(self.records), "folds": self.folds,
                "n_samples": self.n_samples, "n_effective": self.n_effective,
                "reference": {"terms": list(REFERENCE_TERMS), "cv_power_relative": self.reference_cv_power,
                              "motion_correlation": self.reference_motion_correlation},
                "criteria": {"lack_of_fit": LACK_OF_FIT, "undetermined_relative_stderr": UNDETERMINED,
                             "correlation_threshold": CORRELATION_Z / np.sqrt(self.n_effective)},
                "candidates": [c.to_dict() for c in self.candidates]}


def evidence_words(delta_bic: float | None) -> str:
    """Kass and Raftery's (1995) reading of a BIC difference.

    Parameters
    ----------
    delta_bic : float or None
        BIC of the runner-up minus the winner's (None: no runner-up).

    Returns
    -------
    str
        ``very strong`` (> 10), ``strong`` (6-10), ``positive`` (2-6), ``weak`` (< 2);
        ``very strong`` without a runner-up.
    """
    if delta_bic is None or delta_bic > 10:
        return "very strong"
    if delta_bic > 6:
        return "strong"
    if delta_bic > 2:
        return "positive"
    return "weak"


# -- fitting -------------------------------------------------------------------------------------

def _unknowns(kind: str, mechanisms) -> np.ndarray:
    """``T`` (n_p, n_u): the preload restricted to the equilibrium basis (as
    ``power-balance-equilibrium``), the other parameters free."""
    params, sel = parameter_layout(kind)
    is_m0 = np.array([p.name == "m0" for p in params])
    if not is_m0.any():
        return np.eye(len(params))
    Z = equilibrium_preload_basis(mechanisms[0])[np.argmax(sel[is_m0], axis=1)]
    T = np.zeros((len(params), int((~is_m0).sum()) + Z.shape[1]))
    T[np.flatnonzero(~is_m0), np.arange(int((~is_m0).sum()))] = 1.0
    T[np.flatnonzero(is_m0), int((~is_m0).sum()):] = Z
    return T


def _fit(kind: str, T: np.ndarray, q, v, pj):
    """Least squares of the power balance: ``(p, A, target)``, ``A`` the regressor or the
    Gauss-Newton Jacobian at ``p`` (exponential law), in SI."""
    A, target, u_hat = law_regressor(kind, q, v, pj, T)
    B = A @ T
    if u_hat is None:
        scale = np.linalg.norm(B, axis=0)
        scale[scale == 0] = 1.0
        sol, *_ = np.linalg.lstsq(B / scale, target, rcond=None)
        u_hat = sol / scale
    return T @ u_hat, B, target, u_hat


def _blocks(records, folds):
    """Fold index per stacked row: ``folds`` contiguous blocks in every record."""
    out = []
    for r in records:
        n = r.power.size
        out.append(np.minimum((np.arange(n) * folds) // n, folds - 1))
    return np.concatenate(out)


def _reference_columns(q, v):
    cols = [-(_shape(t, q, v) * v) for t in REFERENCE_TERMS]
    return np.concatenate(cols, axis=1)


def _lstsq_predict(B, y, train, test):
    scale = np.linalg.norm(B[train], axis=0)
    scale[scale == 0] = 1.0
    sol, *_ = np.linalg.lstsq(B[train] / scale, y[train], rcond=REFERENCE_RCOND)
    return (B[test] / scale) @ sol


def _autocorrelation_time(x: np.ndarray) -> float:
    """Integrated autocorrelation time (samples), Sokal's window ``M >= 5 tau``."""
    x = x - x.mean()
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    if acf[0] <= 0:
        return 1.0
    acf = acf / acf[0]
    tau = 1.0
    for m in range(1, n // 2):
        tau = 1.0 + 2.0 * acf[1:m + 1].sum()
        if m >= 5.0 * tau:
            break
    return float(max(tau, 1.0))


def _ljung_box(x: np.ndarray, lags: int) -> tuple[float, float]:
    from scipy.stats import chi2

    x = x - x.mean()
    n = x.size
    denom = float(x @ x)
    if denom == 0:
        return 0.0, 1.0
    rho = np.array([float(x[:-k] @ x[k:]) / denom for k in range(1, lags + 1)])
    qstat = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    return qstat, float(chi2.sf(qstat, lags))


def _motion_correlation(resid, q, v) -> dict:
    out = {}
    r = resid - resid.mean()
    nr = np.linalg.norm(r)
    for name in MOTION_FEATURES:
        f = _shape(name, q, v) * v
        f = f - f.mean(axis=0)
        nf = np.linalg.norm(f, axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = (r @ f) / (nr * nf)
        rho = np.where(np.isfinite(rho), rho, 0.0)
        out[name] = float(np.max(np.abs(rho)))
    return out


def _resimulated_fit(records, law, blocks_of_record, fold):
    """Mean over records of the collective-rotation fit (%) on held-out block ``fold``, or
    None if the re-simulation fails."""
    fits = []
    for rec, blk in zip(records, blocks_of_record):
        exp = rec.experiment
        try:
            sim = simulate(rec.mechanism, law, measured_seat_motion(exp), exp.mounts,
                           duration=float(exp.time[-1] - exp.time[0]), sample_rate=exp.sample_rate,
                           gravity=rec.gravity, preload="law", progress=False)
        except PilotdynError:
            return None
        y = exp.collective_angle[rec.keep]
        yh = sim.collective_angle[rec.keep]
        if not np.all(np.isfinite(yh)) or np.abs(sim.truth.q[:, :N_LAW]).max() > 1.0:
            return None
        sel = blk == fold
        fits.append(fit_percent(y[sel], yh[sel]))
    return float(np.mean(fits))


def _versus_truth(record: Record, law: JointLaw, imposed: JointLaw) -> dict:
    """The bias of a candidate on the linearised stiffness, damping and modes (the impedance
    about the initial configuration) against the imposed law.

    ``modes`` lists the imposed law's linearised modes in their order, each with the
    candidate's mode paired with it by :func:`pilotdyn.model.linearization.match_modes`
    (None when the candidate has fewer); ``unmatched_modes`` the candidate's others."""
    from ..model.linearization import linearize, match_modes

    def pct(a, b):
        with np.errstate(divide="ignore", invalid="ignore"):
            e = 100.0 * (a - b) / b
        return [float(x) if np.isfinite(x) else None for x in e]

    out = {"stiffness_error_percent": pct(law.stiffness, imposed.stiffness),
           "damping_error_percent": pct(law.damping, imposed.damping)}
    try:
        mine = linearize(record.mechanism, law, record.gravity, preload="law").modes()
        ref = linearize(record.mechanism, imposed, record.gravity, preload="law").modes()
        match = match_modes(ref, mine)
        out["modes"] = [{"frequency_hz": None if j is None else mine[j].frequency_hz,
                         "damping_ratio": None if j is None else mine[j].damping_ratio,
                         "imposed_frequency_hz": r.frequency_hz, "imposed_damping_ratio": r.damping_ratio,
                         **err}
                        for r, j, err in zip(ref, match.index, match.errors())]
        out["unmatched_modes"] = [mine[j].to_dict() for j in match.unmatched_estimate]
    except PilotdynError as exc:
        out["modes"] = str(exc)
    return out


def compare_laws(records: list[Record], kinds=None, folds: int = 5, resimulate: bool = True,
                 progress=None, imposed: JointLaw | None = None) -> LawComparison:
    """Fit and score every candidate law on the records; choose one or none.

    Parameters
    ----------
    records : list of Record
        One or more records of the same arm (:func:`make_record`); their rows are stacked.
    kinds : sequence of str, optional
        Candidate laws (:data:`pilotdyn.model.laws.LAW_KINDS`); default
        :func:`default_candidates` for the first record's gravity.
    folds : int
        Contiguous blocks per record for the cross-validation (at least 2).
    resimulate : bool
        Also cross-validate the re-simulated collective rotation (one simulation per
        candidate and fold: the costly part).
    progress : bool, optional
        Progress bar over the candidates on standard error (default: when it is a terminal).
    imposed : JointLaw, optional
        The truth of a simulated record: each candidate then reports its bias on the
        linearised stiffness, damping and modes (``versus_truth``).

    Returns
    -------
    LawComparison
    """
    from ..progress import progress_bar

    if not records:
        raise PilotdynError("no record to compare the laws on")
    if folds < 2:
        raise PilotdynError(f"folds must be at least 2, got {folds}")
    kinds = tuple(kinds) if kinds else default_candidates(records[0].gravity)
    for k in kinds:
        if k not in LAW_KINDS:
            raise PilotdynError(f"--laws: {k!r} is not one of {', '.join(LAW_KINDS)}")
    q = np.concatenate([r.q for r in records])
    v = np.concatenate([r.v for r in records])
    pj = np.concatenate([r.power for r in records])
    n = pj.size
    for k in kinds:
        if n <= 2 * len(parameter_layout(k)[0]) * folds:
            raise PilotdynError(f"the records have {n} samples, too few to cross-validate law {k} on {folds} blocks")
    block = _blocks(records, folds)
    blocks_of_record = np.split(block, np.cumsum([r.power.size for r in records])[:-1])
    scale_pj = float(np.sqrt(np.mean(pj**2)))
    mechanisms = [r.mechanism for r in records]

    # the reference model: what the motion can explain
    R = _reference_columns(q, v)
    ref_pred = np.empty(n)
    for b in range(folds):
        test = block == b
        ref_pred[test] = _lstsq_predict(R, pj, ~test, test)
    ref_cv = float(np.sqrt(np.mean((ref_pred - pj) ** 2)))
    all_rows = np.ones(n, dtype=bool)
    ref_resid = _lstsq_predict(R, pj, all_rows, all_rows) - pj
    tau = _autocorrelation_time(ref_resid)
    n_eff = n / tau
    ref_corr = _motion_correlation(ref_resid, q, v)

    scores = []
    with progress_bar(len(kinds), progress) as bar:
        for kind in kinds:
            scores.append(_score(kind, mechanisms, records, q, v, pj, block, blocks_of_record, folds,
                                 resimulate, scale_pj, R, n_eff))
            bar.update(1)

    if imposed is not None:
        from dataclasses import replace

        scores = [replace(sc, versus_truth=_versus_truth(records[0], sc.law, imposed)) for sc in scores]
    fitting = sorted([s for s in scores if s.fits], key=lambda s: s.bic)
    others = sorted([s for s in scores if not s.fits], key=lambda s: s.cv_power)
    ranked = tuple(fitting + others)
    eligible = [s for s in fitting if not s.undeterminable]
    winner, confidence, delta = None, "none", None
    if eligible:
        best = eligible[0]
        winner = best.kind
        rivals = [s for s in eligible if s is not best]
        delta = float(rivals[0].bic - best.bic) if rivals else None
        # a rival with undeterminable parameters but lower BIC does not count against
        confidence = evidence_words(delta if delta is None or delta >= 0 else None)
        cv_best = min(fitting, key=lambda s: s.cv_power)
        extra = len(fitting) - len(eligible)
        words = (f"{winner} is chosen: it fits (the reference model predicts {100 * best.lack_of_fit:.1f} % "
                 f"of its held-out residual) with the lowest BIC among the {len(eligible)} candidate(s) that "
                 f"fit with every parameter determined"
                 + (f" ({extra} more fit with undeterminable parameters)" if extra else ""))
        if rivals:
            words += (f"; the runner-up {rivals[0].kind} has a BIC higher by {delta:.1f}, "
                      f"{confidence} evidence (Kass and Raftery)")
        else:
            words += "; no other candidate fits with every parameter determined"
        words += ("; the held-out power error ranks it first too" if cv_best is best else
                  f"; the held-out power error prefers {cv_best.kind} "
                  f"({cv_best.cv_power:.3g} against {best.cv_power:.3g}), so the choice is less sure")
        if best.cv_collective_fit is not None:
            words += f"; held-out collective-rotation fit {best.cv_collective_fit:.2f} %"
        summary = words + "."
    else:
        best = others[0] if others else None
        summary = "No candidate fits: " + (
            f"the best by held-out power error, {best.kind}, fails ({'; '.join(best.reasons)}). The arm's "
            f"law is outside the candidates: add a family, or see the residual correlations." if best is not None else
            "every candidate that fits has undeterminable parameters.")
        if fitting and not eligible:
            summary = ("No candidate fits with determinable parameters: "
                       + ", ".join(f"{s.kind} ({', '.join(s.undeterminable)})" for s in fitting) + ".")
    return LawComparison(candidates=ranked, winner=winner, confidence=confidence, summary=summary,
                         reference_cv_power=ref_cv / scale_pj, n_samples=n, n_effective=float(n_eff),
                         records=tuple(r.name for r in records), folds=folds, delta_bic=delta,
                         reference_motion_correlation=ref_corr)


def _residual_gain(resid, R, block, folds) -> float:
    """Fraction of a held-out residual (W, (n,)) that the reference columns ``R`` (n, m)
    predict out of sample: ``1 - sum (e - ê)^2 / sum e^2``, ``ê`` fitted on the other blocks
    (negative when they predict nothing)."""
    pred = np.empty_like(resid)
    for b in range(folds):
        test = block == b
        pred[test] = _lstsq_predict(R, resid, ~test, test)
    den = float(resid @ resid)
    return 1.0 - float((resid - pred) @ (resid - pred)) / den if den > 0 else 0.0


def _score(kind, mechanisms, records, q, v, pj, block, blocks_of_record, folds, resimulate, scale_pj,
           R, n_eff) -> CandidateScore:
    params, _ = parameter_layout(kind)
    T = _unknowns(kind, mechanisms)
    p, B, target, u_hat = _fit(kind, T, q, v, pj)
    law = JointLaw(kind, np.where([pp.name == "theta" for pp in params], np.maximum(p, 1e-12), p))
    resid = law.power_regressor(q, v) @ law.values - pj
    n, n_u = pj.size, T.shape[1]
    rss = float(resid @ resid)
    # identifiability: singular values of the column-scaled regressor, standard errors
    scale = np.linalg.norm(B, axis=0)
    scale[scale == 0] = 1.0
    sv = np.linalg.svd(B / scale, compute_uv=False)
    sv = sv / sv[0]
    Bs = B / scale
    with np.errstate(divide="ignore", invalid="ignore"):
        cov_u = np.linalg.pinv(Bs.T @ Bs, rcond=1e-15) / np.outer(scale, scale) * (rss / max(n - n_u, 1)) * (n / n_eff)
    # jackknife over the folds
    est = []
    pred = np.empty(n)
    collective = []
    for b in range(folds):
        test = block == b
        pb, *_ = _fit(kind, T, q[~test], v[~test], pj[~test])
        est.append(pb)
        law_b = _safe_law(kind, params, pb)
        pred[test] = law_b.power_regressor(q[test], v[test]) @ law_b.values
        if resimulate:
            collective.append(_resimulated_fit(records, law_b, blocks_of_record, b))
    est = np.array(est)
    jack = np.sqrt((folds - 1) / folds * np.sum((est - est.mean(axis=0)) ** 2, axis=0))
    stderr = np.maximum(np.sqrt(np.clip(np.diag(T @ cov_u @ T.T), 0, None)), jack)
    rel = np.abs(stderr) / np.maximum(np.abs(p), 1e-300)
    undeterminable = tuple(pp.label for pp, r_ in zip(params, rel) if r_ > UNDETERMINED
                           and pp.name not in HIGHER_ORDER)
    poorly = tuple(pp.label for pp, r_ in zip(params, rel) if POORLY_IDENTIFIABLE < r_ <= UNDETERMINED
                   and pp.name != "m0")
    cv = float(np.sqrt(np.mean((pred - pj) ** 2)))
    lof = _residual_gain(pred - pj, R, block, folds)
    # residuals below the power balance's numerical precision are no evidence: floored there
    loglik_term = n_eff * np.log(max(rss / n, (PRECISION * scale_pj) ** 2))
    aic = float(2 * n_u + loglik_term)
    bic = float(n_u * np.log(n_eff) + loglik_term)
    lb, lb_p = _ljung_box(resid, LJUNG_BOX_LAGS)
    corr = _motion_correlation(resid, q, v)
    reasons = []
    if cv / scale_pj > PRECISION and lof > LACK_OF_FIT:
        reasons.append(f"the reference model predicts {100 * lof:.1f} % of its held-out residual "
                       f"(limit {100 * LACK_OF_FIT:.0f} %)")
    cv_coll = None
    if resimulate:
        if any(c is None for c in collective):
            reasons.append("its re-simulation diverges or collapses")
        else:
            cv_coll = float(np.mean(collective))
    nonphys = [pp.label for pp, val, err in zip(params, law.values, stderr)
               if pp.name in NON_NEGATIVE and val < -2.0 * err]
    if nonphys:
        reasons.append("non-physical " + ", ".join(nonphys))
    return CandidateScore(kind=kind, law=law, n_parameters=n_u, residual_rms=float(np.sqrt(rss / n)),
                          cv_power=cv / scale_pj, lack_of_fit=float(lof), cv_collective_fit=cv_coll,
                          aic=aic, bic=bic, singular_values=sv, stderr=stderr,
                          undeterminable=undeterminable, poorly_identifiable=poorly, ljung_box=lb,
                          ljung_box_p=lb_p, motion_correlation=corr, fits=not reasons,
                          reasons=tuple(reasons), linearised_stiffness=law.stiffness,
                          linearised_damping=law.damping)


def _safe_law(kind, params, p):
    return JointLaw(kind, np.where([pp.name == "theta" for pp in params], np.maximum(p, 1e-12), p))
