"""The information limit of one record on the arm's impedance (issue 17: how far a number can
be trusted, and what test would pin it down).

The impedance on the independent coordinates ``z = (collective, grip)`` is fitted from the
record's two channels that carry it, the collective angle ``z_c`` (the collective sensor,
fused with the gyroscopes) and the grip rate ``ż_g`` (the gyroscopes). Near ``q0`` the arm is
the linear reduced model driven by the seat,

    Z(ω) z(ω) = b a(ω),        Z(ω) = K - ω² M + iω R

(``M``, ``K``, ``R`` of shape (2, 2), ``b`` (2, 3) the reduced force per unit seat acceleration,
``a`` the measured seat acceleration). With errors ``e = (e_c, e_g)`` on the two channels that
are Gaussian, stationary and independent of the seat input, with auto- and cross-spectra
``S(ω)`` (2 x 2), the Fisher information of one record on the six entries
``θ = (K00, K01, K11, R00, R01, R11)`` is, in the frequency domain (Whittle),

    F = Σ_k 2 Re( D_kᴴ Σ_k⁻¹ D_k ),     D_k = ∂(z_c, iω z_g)/∂θ at ω_k,
    ∂z/∂θ_p = -Z⁻¹ (∂Z/∂θ_p) z,        Σ_k = S(ω_k) n f_s / 2

(``n`` samples at ``f_s``; ``S`` one-sided) and ``F⁻¹`` bounds the covariance of every unbiased
estimator of ``θ`` from those channels (Cramér-Rao). For errors that are not Gaussian it is
the covariance of the best linear unbiased estimator with those spectra (Gauss-Markov), which
bounds every least-squares and instrumental-variable fit (a weighted fit whose weights come
from the record, to first order). ``M`` and ``b`` are taken as known (they come from the body
model) and the seat acceleration as exact, so the bound is a floor: the record cannot tell
the entries better, whatever the estimator does with it.

On a simulated record the error spectra are measured, not modelled: the record's channels
minus the simulation's own, by Welch's method, after the errors' systematic part (a
combination of the true motion: a clock shift, a gain, a cross-talk; a bias of the record, not
noise) is regressed out. That is what makes the bound one of the chain, not of an idealised
sensor (the collective equation's in-band residual is 12-34 times what a white-noise model of
the sensors predicts on the virtual measured test, docs/measured.md). Options: the coupling
left free (each equation its own, the bound of a fit that does not use the symmetry), and the
gyroscopes' own collective rate as a third channel. ``bench/offdiag.py bound`` and ``pilotdyn
design`` (the impedance requirements) report the bound beside the fit's own scatter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import csd

from ..errors import PilotdynError

__all__ = ["ImpedanceBound", "impedance_bound", "motion_bound", "gyroscope_collective_rate_density",
           "records_for_standard_error", "ENTRIES", "FREE_ENTRIES"]

#: the impedance's independent entries (``coupling="symmetric"``), the order of :attr:`ImpedanceBound.stderr`
ENTRIES = ("K[00]", "K[01]", "K[11]", "R[00]", "R[01]", "R[11]")
#: the entries of ``coupling="free"``: each equation its own coupling, as the noise-weighted fit
#: reads it from the collective equation (``K[01]``, ``R[01]``)
FREE_ENTRIES = ("K[00]", "K[01]", "K[10]", "K[11]", "R[00]", "R[01]", "R[10]", "R[11]")
_SYM = ((0, 0), (0, 1), (1, 1))
_FREE = ((0, 0), (0, 1), (1, 0), (1, 1))


def records_for_standard_error(sd_percent, target_percent: float) -> np.ndarray:
    """Records whose mean has a standard error of ``target_percent`` when one record's scatter
    is ``sd_percent``: ``ceil((sd / target)²)``, at least 1 (averaging cannot remove a bias).

    Parameters
    ----------
    sd_percent : array_like
        %, one record's standard deviation per entry (any shape).
    target_percent : float
        %.

    Returns
    -------
    ndarray of int, the shape of ``sd_percent``
    """
    return np.maximum(1, np.ceil((np.asarray(sd_percent, dtype=float) / float(target_percent)) ** 2)).astype(int)


@dataclass(frozen=True)
class ImpedanceBound:
    """The information limit of one record on the impedance.

    Attributes
    ----------
    covariance : ndarray of shape (p, p)
        ``F⁻¹`` of the entries ``entries`` (N m/rad for ``K``, N m s/rad for ``R``); p = 6
        (symmetric coupling, :data:`ENTRIES`) or 8 (free, :data:`FREE_ENTRIES`).
    stderr : ndarray of shape (p,)
        Its square-rooted diagonal: the smallest standard deviation of an unbiased estimate of
        each entry from this record.
    percent : ndarray of shape (p,)
        ``stderr`` in % of each entry's magnitude (of the model the bound was evaluated at).
    n_samples : int
        Samples of the record used.
    frequencies : tuple of float
        Hz, the lowest and highest frequency summed.
    entries : tuple of str
        Names of the entries, in order.
    """

    covariance: np.ndarray
    stderr: np.ndarray
    percent: np.ndarray
    n_samples: int
    frequencies: tuple
    entries: tuple = ENTRIES

    def records_for(self, target_percent: float) -> np.ndarray:
        """Records whose mean can reach a standard error of ``target_percent`` at best,
        ``ceil((percent / target)²)`` (at least 1), shape (p,)."""
        return records_for_standard_error(self.percent, target_percent)


def _response(M, K, R, b, A, w):
    """``Z(ω) = K - ω² M + iω R`` (m, 2, 2) and the model's ``z = Z⁻¹ b a`` (m, 2, 1) on the
    bins ``w`` (rad/s, (m,)) for the seat acceleration's DFT ``A`` (m, 3)."""
    Z = K[None] - w[:, None, None] ** 2 * M[None] + 1j * w[:, None, None] * R[None]
    return Z, np.linalg.solve(Z, (A @ b.T)[:, :, None])


def impedance_bound(mass: np.ndarray, stiffness: np.ndarray, damping: np.ndarray, seat_input: np.ndarray,
                    time: np.ndarray, seat_acceleration: np.ndarray, collective_error: np.ndarray,
                    grip_rate_error: np.ndarray, low_hz: float = 0.3, high_hz: float | None = None,
                    nperseg: int = 256, cross: bool = True,
                    systematic: str = "remove", motion: np.ndarray | None = None,
                    coupling: str = "symmetric", collective_rate_density: float | None = None) -> ImpedanceBound:
    """The Cramér-Rao (Gauss-Markov) bound of one record on the impedance (module docstring).

    Parameters
    ----------
    mass : ndarray of shape (2, 2)
        kg m², the reduced inertia ``M_z`` at ``q0`` (``Impedance.mass``).
    stiffness, damping : ndarray of shape (2, 2)
        N m/rad, N m s/rad: the impedance the bound is evaluated at (the law's, on a simulated
        record).
    seat_input : ndarray of shape (2, 3)
        N m per m/s², ``b`` (the reduced force per unit seat acceleration, world axes).
    time : ndarray of shape (n,)
        s, uniform.
    seat_acceleration : ndarray of shape (n, 3)
        m/s², world: the input that drives the model.
    collective_error : ndarray of shape (n,)
        rad: the record's collective coordinate minus the true one.
    grip_rate_error : ndarray of shape (n,)
        rad/s: the record's grip rate minus the true one.
    low_hz : float
        Hz, the lowest frequency summed (the fit's lower band edge; below it the grip
        coordinate is the smoother's high-pass).
    high_hz : float, optional
        Hz, the highest (default 0.4 times the sample rate, the import's anti-alias cut-off).
    nperseg : int
        Samples per Welch segment of the error spectra.
    cross : bool
        With the two errors' cross-spectrum (default); ``False`` takes them as independent.
    systematic : {'remove', 'keep'}
        ``remove`` (default): the part of the errors that is a linear combination of the arm's
        own motion (the model's ``z``, ``ż``, ``z̈`` driven by the seat: a gain, a time shift, a
        cross-talk from a clock or mounting error; the record's systematic error, a bias of the
        fit that changes from record to record, not noise independent of the input, which the
        bound assumes) is regressed out of the errors before their spectra are taken; the bound
        is then that of the noise alone, smaller, and still a floor. ``keep``: the errors whole.
    motion : ndarray of shape (n, p), optional
        The true motion's signals the systematic error is a combination of (e.g. ``z``, ``ż``,
        ``z̈`` of both coordinates, :func:`motion_bound`'s). Default: the linear model's response
        to the seat, computed periodic (its start-up transient is then not in it: on a 12 s
        record that left a clock error's 1.7 ms shift in the errors and the bound 20 times
        too large).
    coupling : {'symmetric', 'free'}
        ``symmetric`` (default): ``K``, ``R`` symmetric, the entries :data:`ENTRIES`, the bound
        of every estimator; ``free``: each equation's coupling its own unknown
        (:data:`FREE_ENTRIES`), the bound of an estimator that does not use the symmetry, as the
        noise-weighted fit reading the coupling from the collective equation.
    collective_rate_density : float, optional
        rad/s/√Hz (one-sided): a third channel, the collective's rate as the gyroscopes alone
        measure it, with white noise of this density independent of the other two (the
        smoother fuses it into the collective angle; as its own channel it bounds what a
        better fusion could add).

    Returns
    -------
    ImpedanceBound

    Raises
    ------
    PilotdynError
        Arrays of mismatched shapes, a non-uniform or too short record, or an empty band.
    """
    t = np.asarray(time, dtype=float)
    a = np.asarray(seat_acceleration, dtype=float)
    ec, eg = np.asarray(collective_error, dtype=float), np.asarray(grip_rate_error, dtype=float)
    n = t.size
    if a.shape != (n, 3) or ec.shape != (n,) or eg.shape != (n,):
        raise PilotdynError(f"impedance bound: time {t.shape}, seat acceleration {a.shape}, errors "
                            f"{ec.shape} and {eg.shape} do not match (n,), (n, 3), (n,), (n,)")
    if coupling not in ("symmetric", "free"):
        raise PilotdynError(f"impedance bound: coupling must be 'symmetric' or 'free', got {coupling!r}")
    if n < 2 * nperseg:
        raise PilotdynError(f"impedance bound: {n} samples, fewer than two Welch segments of {nperseg}")
    dt = np.diff(t)
    if np.ptp(dt) > 1e-6 * np.median(dt):
        raise PilotdynError("impedance bound: the time base is not uniform")
    rate = 1.0 / float(np.median(dt))
    high = 0.4 * rate if high_hz is None else float(high_hz)
    M, K, R = (np.asarray(x, dtype=float) for x in (mass, stiffness, damping))
    b = np.asarray(seat_input, dtype=float)
    ec, eg = ec - ec.mean(), eg - eg.mean()
    if systematic == "remove":
        # the part of the errors that is a linear combination of the arm's own motion (its
        # coordinates, rates and accelerations: a gain, a time shift, a cross-talk, the
        # record's systematic error, which makes a bias, not scatter) regressed out
        if motion is None:                                           # the model's, periodic
            wf = 2.0 * np.pi * np.fft.rfftfreq(n, 1.0 / rate)[1:]
            zf = _response(M, K, R, b, np.fft.rfft(a - a.mean(axis=0), axis=0)[1:], wf)[1][:, :, 0]
            X = np.column_stack([np.fft.irfft(np.r_[0.0, (1j * wf) ** d * zf[:, c]], n=n)
                                 for c in range(2) for d in range(3)])
        else:
            X = np.asarray(motion, dtype=float)
            if X.ndim != 2 or X.shape[0] != n:
                raise PilotdynError(f"impedance bound: the motion regressors {X.shape} do not match ({n}, p)")
        X = X - X.mean(axis=0)
        X /= np.maximum(np.linalg.norm(X, axis=0), 1e-300)
        beta = np.linalg.lstsq(X, np.column_stack([ec, eg]), rcond=None)[0]
        # (a least-squares residual keeps (n - p)/n of the noise: undone)
        r = (np.column_stack([ec, eg]) - X @ beta) * np.sqrt(n / (n - X.shape[1]))
        ec, eg = r[:, 0], r[:, 1]
    elif systematic != "keep":
        raise PilotdynError(f"impedance bound: systematic must be 'remove' or 'keep', got {systematic!r}")
    # error spectra (one-sided), interpolated on the record's DFT bins
    f_w, pcc = csd(ec, ec, fs=rate, nperseg=nperseg)
    _, pgg = csd(eg, eg, fs=rate, nperseg=nperseg)
    _, pcg = csd(ec, eg, fs=rate, nperseg=nperseg)
    freqs = np.fft.rfftfreq(n, 1.0 / rate)
    k = np.nonzero((freqs >= low_hz) & (freqs <= high))[0]
    if k.size == 0:
        raise PilotdynError(f"impedance bound: no frequency between {low_hz:g} and {high:g} Hz")
    w = 2.0 * np.pi * freqs[k]
    Scc = np.interp(freqs[k], f_w, pcc.real)
    Sgg = np.interp(freqs[k], f_w, pgg.real)
    Scg = (np.interp(freqs[k], f_w, pcg.real) + 1j * np.interp(freqs[k], f_w, pcg.imag)) if cross \
        else np.zeros(k.size, complex)
    ch = 2 if collective_rate_density is None else 3
    Sig = np.zeros((k.size, ch, ch), complex)
    Sig[:, 0, 0], Sig[:, 1, 1], Sig[:, 0, 1], Sig[:, 1, 0] = Scc, Sgg, Scg, np.conj(Scg)
    if ch == 3:
        Sig[:, 2, 2] = float(collective_rate_density) ** 2
    Sig *= n * rate / 2.0                                            # E|DFT|² of the errors
    Z, z = _response(M, K, R, b, np.fft.rfft(a - a.mean(axis=0), axis=0)[k], w)   # Z z = b a
    pairs = _SYM if coupling == "symmetric" else _FREE
    m = len(pairs)
    D = np.empty((k.size, ch, 2 * m), complex)
    for p in range(2 * m):
        E = np.zeros((2, 2))
        i, j = pairs[p % m]
        E[i, j] = 1.0
        if coupling == "symmetric":
            E[j, i] = 1.0
        dZ = E[None] * (1.0 if p < m else 1j * w[:, None, None])
        dz = -np.linalg.solve(Z, dZ @ z)[:, :, 0]                    # ∂z/∂θ_p = -Z⁻¹ ∂Z z
        D[:, 0, p], D[:, 1, p] = dz[:, 0], 1j * w * dz[:, 1]         # (z_c, ż_g)
        if ch == 3:
            D[:, 2, p] = 1j * w * dz[:, 0]                           # ż_c, the gyroscopes' own
    F = 2.0 * np.real(np.einsum("kip,kiq->pq", D.conj(), np.linalg.solve(Sig, D)))
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        raise PilotdynError(f"impedance bound: the record carries no information on the impedance between "
                            f"{freqs[k[0]]:g} and {freqs[k[-1]]:g} Hz (no seat input there?)") from None
    se = np.sqrt(np.diag(cov))
    theta = np.array([mat[i, j] for mat in (K, R) for i, j in pairs])
    return ImpedanceBound(covariance=cov, stderr=se, percent=100.0 * se / np.abs(theta), n_samples=n,
                          frequencies=(float(freqs[k[0]]), float(freqs[k[-1]])),
                          entries=ENTRIES if coupling == "symmetric" else FREE_ENTRIES)


def motion_bound(mechanism, law, gravity: np.ndarray, motion, q_true: np.ndarray, v_true: np.ndarray,
                 edge: float = 1.0, low_hz: float = 0.3, nperseg: int = 256,
                 coupling: str = "symmetric", collective_rate_density: float | None = None) -> ImpedanceBound:
    """The information limit of a reconstructed motion on the impedance, at a known law.

    The errors are the motion's collective coordinate and grip rate minus the true ones, their
    systematic part (a combination of the true ``z``, ``ż``, ``z̈``) regressed out; the model is
    the law's reduced impedance and the body model's reduced inertia and seat input at ``q0``
    (:func:`pilotdyn.estimation.impedance.impedance_of_law`,
    :func:`pilotdyn.estimation.impedance.seat_input`), driven by the motion's seat acceleration.

    Parameters
    ----------
    mechanism : Mechanism
        The arm the motion was reconstructed on.
    law : JointLaw
        The law the record was simulated with.
    gravity : ndarray of shape (3,)
        m/s^2, world.
    motion : Motion
        ``q``, ``v`` (n, 8) rad, rad/s relative to the seat, ``seat_acceleration`` (n, 3) m/s^2
        world, on ``time`` (n,) s.
    q_true, v_true : ndarray of shape (n, 8)
        rad, rad/s: the simulation's own on ``motion.time``
        (:func:`pilotdyn.io.measured.exported_truth` for a measured set).
    edge : float
        s left out at either end (the smoother's and filters' end effects).
    low_hz : float
        Hz, the lowest frequency summed (the noise-weighted fit's).
    nperseg : int
        Samples per Welch segment.
    coupling : {'symmetric', 'free'}
        As :func:`impedance_bound`'s.
    collective_rate_density : float, optional
        As :func:`impedance_bound`'s (:func:`gyroscope_collective_rate_density`).

    Returns
    -------
    ImpedanceBound
    """
    from ..estimation.impedance import impedance_of_law, seat_input
    from ..model.mechanism import COLLECTIVE, GRIP

    K, R, M = impedance_of_law(mechanism, law, gravity)
    t = np.asarray(motion.time, dtype=float)
    keep = (t >= t[0] + edge) & (t <= t[-1] - edge)
    q_true, v_true = np.asarray(q_true, dtype=float), np.asarray(v_true, dtype=float)
    if q_true.shape != motion.q.shape or v_true.shape != motion.v.shape:
        raise PilotdynError(f"impedance bound: the true motion {q_true.shape}, {v_true.shape} does not match "
                            f"the record's {motion.q.shape}")
    a_true = np.gradient(v_true, t, axis=0)
    signals = np.column_stack([x[keep][:, j] for j in (COLLECTIVE, GRIP) for x in (q_true, v_true, a_true)])
    return impedance_bound(M, K, R, seat_input(mechanism), t[keep], np.asarray(motion.seat_acceleration)[keep],
                           motion.q[keep, COLLECTIVE] - q_true[keep, COLLECTIVE],
                           motion.v[keep, GRIP] - v_true[keep, GRIP], low_hz=low_hz, nperseg=nperseg,
                           motion=signals, coupling=coupling, collective_rate_density=collective_rate_density)


def gyroscope_collective_rate_density(mechanism, segments, gyro_density: float) -> float:
    """The noise density of the collective's rate as the gyroscopes alone measure it.

    The least-squares estimate of the mechanism's two rates from the gyroscopes on
    ``segments`` (each axis white with ``gyro_density``; the rate model at ``q0``,
    :func:`pilotdyn.estimation.calibration.rate_model`) projected on the collective coordinate.

    Parameters
    ----------
    mechanism : Mechanism
    segments : sequence of str
        The segments carrying a gyroscope (one per sensor).
    gyro_density : float
        rad/s/√Hz, per axis (one-sided).

    Returns
    -------
    float
        rad/s/√Hz.
    """
    from ..estimation.calibration import rate_model

    model = rate_model(mechanism, set(segments))
    G = sum(model.segment_rates[s].T @ model.segment_rates[s] for s in segments)
    c = model.collective
    return float(gyro_density) * float(np.sqrt(c @ np.linalg.solve(G, c)))
