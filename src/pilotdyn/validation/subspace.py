"""Signal-level validation tools: subspace state-space models, poles, FRF and fit.

These tools work on sampled signals only and know nothing of the arm mechanism. They
serve the validation step of the pipeline (paper Section 4.1, Tables 7, 10, 13, 15,
17): discrete-time state-space models identified by N4SID from the seat acceleration
of the excited axes to the collective rotation (``identify_modes``: decimated to the
band of interest, order from the Hankel singular values, poles checked across orders;
``identify_state_space`` for a given order), their poles as frequency (Hz) and damping
ratio, the (multiple-input) H1 frequency response of the feedthrough and the fit
between two time histories.

Conventions (see ``docs/subspace.md``)
--------------------------------------
* Arrays of samples are laid out samples × components: a signal is ``(n_samples,)``
  or ``(n_samples, n_channels)``; SI units throughout (s, Hz, the signals' own units).
* A discrete pole ``z`` maps to the continuous pole ``s = ln(z) / dt`` (principal
  branch of the logarithm); its frequency is ``|s| / (2 π)`` in Hz and its damping
  ratio ``-Re(s) / |s|``.
* A complex-conjugate pair is reported once; a real pole is reported on its own, with
  frequency ``|s| / (2 π)`` and damping ratio ``-Re(s)/|s|`` = 1 when stable (−1 when
  unstable, so that an unstable identified model is never hidden).

The subspace step (block-Hankel matrices, LQ factorisation, SVD) is the maintained
``nfoursid`` package; the system matrices are then taken from the extended
observability matrix (shift invariance for ``A``, least squares for ``B``, ``D``),
because ``nfoursid``'s own state-sequence regression is badly biased with a coloured
input and output noise (measured figures in ``docs/subspace.md``). ``nfoursid`` is used
through a subclass that replaces one private step by the same computation with an
economy-size SVD: the stock version forms an ``(n_samples, n_samples)`` matrix.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.signal

from ..checks import check_positive
from ..errors import PilotdynError
from ..model.linearization import Mode, one_per_pair, sort_modes

__all__ = [
    "ContinuousStateSpace",
    "StateSpaceModel",
    "FrequencyResponseEstimate",
    "identify_state_space",
    "ModalIdentification",
    "identify_modes",
    "decimation_factor",
    "decimate_record",
    "select_order",
    "modal_parameters",
    "frequency_response_h1",
    "fit_percent",
    "state_space_to_dict",
    "to_control",
]

#: Relative size of the imaginary part of a matrix logarithm below which it is dropped.
_LOGM_IMAG_TOL = 1e-8


class ContinuousStateSpace(NamedTuple):
    """Continuous-time matrices ``ẋ = A x + B u``, ``y = C x + D u``.

    Attributes
    ----------
    A : ndarray of shape (n_states, n_states)
        1/s.
    B : ndarray of shape (n_states, n_inputs)
        State units per input unit per second.
    C : ndarray of shape (n_outputs, n_states)
    D : ndarray of shape (n_outputs, n_inputs)
        Output units per input unit.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class FrequencyResponseEstimate(NamedTuple):
    """H1 estimate of a frequency response; unpacks as ``f, H, coherence``.

    Attributes
    ----------
    frequency_hz : ndarray of shape (n_frequencies,)
        Hz, from 0 to the Nyquist frequency.
    response : ndarray of shape (n_frequencies,), complex
        ``H1 = S_uy / S_uu``, output units per input unit.
    coherence : ndarray of shape (n_frequencies,)
        Magnitude-squared coherence ``|S_uy|² / (S_uu S_yy)``, in [0, 1].
    """

    frequency_hz: np.ndarray
    response: np.ndarray
    coherence: np.ndarray


# --------------------------------------------------------------------------- checks

def _check_int(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise PilotdynError(f"{name} must be an integer, got {type(value).__name__}.")
    if value < minimum:
        raise PilotdynError(f"{name} must be at least {minimum}, got {value}.")
    return int(value)


def _check_signal(x, name: str, max_ndim: int = 2) -> np.ndarray:
    """Return ``x`` as a finite float array of shape (n_samples,) or (n_samples, n)."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise PilotdynError(f"{name} must be an array of real numbers.") from None
    if arr.ndim == 0 or arr.ndim > max_ndim:
        shapes = "(n_samples,)" if max_ndim == 1 else "(n_samples,) or (n_samples, n_channels)"
        raise PilotdynError(f"{name} must have shape {shapes}, got shape {arr.shape}.")
    if arr.size == 0:
        raise PilotdynError(f"{name} is empty.")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise PilotdynError(f"{name} contains {bad} NaN or infinite value(s).")
    return arr


def _check_same_length(u: np.ndarray, y: np.ndarray, names=("u", "y")) -> None:
    if u.shape[0] != y.shape[0]:
        raise PilotdynError(f"{names[0]} and {names[1]} must have the same number of samples, "
                            f"got {u.shape[0]} and {y.shape[0]}.")


def _check_matrix(M, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    try:
        arr = np.array(M, dtype=float)
    except (TypeError, ValueError):
        raise PilotdynError(f"{name} must be a real matrix.") from None
    if arr.ndim != 2 or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise PilotdynError(f"{name} must have shape {want}, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise PilotdynError(f"{name} contains NaN or infinite values.")
    return arr


# ---------------------------------------------------------------------------- poles

def modal_parameters(A_continuous) -> list[Mode]:
    """Poles of a continuous-time state matrix as frequency and damping ratio.

    Parameters
    ----------
    A_continuous : array_like of shape (n_states, n_states)
        Continuous state matrix, 1/s (e.g. the linearised mechanism or
        ``StateSpaceModel.to_continuous().A``).

    Returns
    -------
    list of Mode
        One entry per complex-conjugate pair and per real pole, in the order of
        :func:`pilotdyn.model.linearization.sort_modes` (frequency, then damping ratio):
        ``frequency_hz = |s|/(2π)``, ``damping_ratio = -Re(s)/|s|``.

    Raises
    ------
    PilotdynError
        If ``A_continuous`` is not a finite real square matrix.
    """
    A = _check_matrix(A_continuous, "A_continuous", (None, None))
    if A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise PilotdynError(f"A_continuous must be a non-empty square matrix, got shape {A.shape}.")
    s = one_per_pair(np.linalg.eigvals(A))
    return sort_modes([Mode.of_pole(complex(x)) for x in s])


# -------------------------------------------------------------------------- the model

@dataclasses.dataclass(frozen=True, eq=False)
class StateSpaceModel:
    """Discrete-time state-space model ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``.

    Parameters
    ----------
    A : ndarray of shape (n_states, n_states)
        Discrete state matrix (dimensionless).
    B : ndarray of shape (n_states, n_inputs)
    C : ndarray of shape (n_outputs, n_states)
    D : ndarray of shape (n_outputs, n_inputs)
        Output units per input unit.
    dt : float
        Sample time, s.

    The matrices are stored as read-only copies. The state basis is arbitrary (that of
    the identification); poles, frequency responses and simulations do not depend on it.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def __post_init__(self):
        dt = check_positive(self.dt, "dt")
        A = _check_matrix(self.A, "A", (None, None))
        n = A.shape[0]
        if A.shape[1] != n or n == 0:
            raise PilotdynError(f"A must be a non-empty square matrix, got shape {A.shape}.")
        B = _check_matrix(self.B, "B", (n, None))
        C = _check_matrix(self.C, "C", (None, n))
        D = _check_matrix(self.D, "D", (C.shape[0], B.shape[1]))
        for name, arr in (("A", A), ("B", B), ("C", C), ("D", D)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dt", dt)

    # sizes -------------------------------------------------------------------------
    @property
    def order(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return self.C.shape[0]

    @property
    def sample_rate_hz(self) -> float:
        """``1 / dt``, Hz."""
        return 1.0 / self.dt

    # poles -------------------------------------------------------------------------
    @property
    def discrete_poles(self) -> np.ndarray:
        """Eigenvalues ``z`` of ``A``, ndarray of shape (n_states,), complex."""
        return np.linalg.eigvals(self.A).astype(complex)

    @property
    def continuous_poles(self) -> np.ndarray:
        """``s = ln(z) / dt`` for every eigenvalue z of ``A``, 1/s, shape (n_states,), complex.

        Principal branch: ``|Im s| ≤ π/dt``; a real negative z gives ``Im s = π/dt``.
        """
        with np.errstate(divide="ignore"):
            return np.log(self.discrete_poles) / self.dt

    def poles(self) -> list[Mode]:
        """Modes as ``Mode(frequency_hz, damping_ratio)``, sorted by frequency (then damping ratio).

        One entry per complex-conjugate pair of discrete poles and one per real
        discrete pole; ``s = ln(z)/dt``, ``frequency_hz = |s|/(2π)``,
        ``damping_ratio = -Re(s)/|s|`` (1 for a stable real pole). A real negative z
        has no real continuous counterpart; it is reported once, at
        ``|s|/(2π) ≥ 1/(2 dt)``, i.e. at or above the Nyquist frequency.

        Returns
        -------
        list of Mode
        """
        z = one_per_pair(self.discrete_poles)
        with np.errstate(divide="ignore"):
            s = np.log(z) / self.dt
        return sort_modes([Mode.of_pole(complex(x)) for x in s])

    # responses ---------------------------------------------------------------------
    def frequency_response(self, f_hz) -> np.ndarray:
        """Frequency response ``H(e^{j 2π f dt}) = C (zI − A)⁻¹ B + D``.

        Parameters
        ----------
        f_hz : array_like of shape (n_frequencies,)
            Frequencies, Hz (meaningful up to the Nyquist frequency ``1/(2 dt)``).

        Returns
        -------
        ndarray, complex
            Shape (n_frequencies,) for a single-input single-output model, otherwise
            (n_frequencies, n_outputs, n_inputs); output units per input unit.
        """
        f = _check_signal(f_hz, "f_hz", max_ndim=1)
        z = np.exp(2j * np.pi * f * self.dt)
        eye = np.eye(self.order)
        H = np.empty((f.size, self.n_outputs, self.n_inputs), dtype=complex)
        for k, zk in enumerate(z):
            H[k] = self.C @ np.linalg.solve(zk * eye - self.A, self.B) + self.D
        if self.n_inputs == 1 and self.n_outputs == 1:
            return H[:, 0, 0]
        return H

    def simulate(self, u, x0=None) -> np.ndarray:
        """Output of the model driven by ``u`` from the initial state ``x0``.

        Parameters
        ----------
        u : array_like of shape (n_samples,) or (n_samples, n_inputs)
            Input samples at the model's sample time, input units.
        x0 : array_like of shape (n_states,), optional
            Initial state; zero by default.

        Returns
        -------
        ndarray of shape (n_samples,) or (n_samples, n_outputs)
            1-D when the model has one output.
        """
        u = _check_signal(u, "u")
        u2 = u.reshape(u.shape[0], -1)
        if u2.shape[1] != self.n_inputs:
            raise PilotdynError(f"u must have {self.n_inputs} column(s), got {u2.shape[1]}.")
        x = np.zeros(self.order) if x0 is None else _check_signal(x0, "x0", max_ndim=1)
        if x.shape != (self.order,):
            raise PilotdynError(f"x0 must have shape ({self.order},), got {x.shape}.")
        _, y, _ = scipy.signal.dlsim((self.A, self.B, self.C, self.D, self.dt), u2, x0=x)
        return y[:, 0] if self.n_outputs == 1 else y

    # conversion --------------------------------------------------------------------
    def to_continuous(self) -> ContinuousStateSpace:
        """Continuous-time equivalent, inverting the zero-order-hold discretisation.

        ``[[A_c, B_c], [0, 0]] = logm([[A, B], [0, I]]) / dt``; ``C`` and ``D`` are kept.
        ``A_c`` (hence the poles) does not depend on the hold assumption; ``B_c`` and
        ``D`` are the zero-order-hold ones.

        Returns
        -------
        ContinuousStateSpace

        Raises
        ------
        PilotdynError
            If the model has a discrete pole on the closed negative real axis (or at 0),
            which has no real continuous counterpart.
        """
        z = self.discrete_poles
        if np.any((np.abs(z.imag) <= 1e-12 * np.maximum(1.0, np.abs(z))) & (z.real <= 0.0)):
            raise PilotdynError("model has a discrete pole on the negative real axis or at 0, "
                                "which has no real continuous-time equivalent.")
        n, m = self.order, self.n_inputs
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = self.A
        aug[:n, n:] = self.B
        aug[n:, n:] = np.eye(m)
        L = scipy.linalg.logm(aug) / self.dt
        if np.iscomplexobj(L):
            scale = max(float(np.max(np.abs(L))), 1.0 / self.dt)
            if np.max(np.abs(L.imag)) > _LOGM_IMAG_TOL * scale:
                raise PilotdynError("model has no real continuous-time equivalent "
                                    "(complex matrix logarithm).")
            L = L.real
        return ContinuousStateSpace(L[:n, :n].copy(), L[:n, n:].copy(),
                                    np.array(self.C), np.array(self.D))


# -------------------------------------------------------------------- identification

#: Names accepted by ``identify_state_space(method=...)``.
METHODS = ("observability", "state-sequence")


def _nfoursid_class():
    """``nfoursid.NFourSID`` with the state-sequence SVD done in economy size.

    The stock ``_get_observability_matrix_decomposition`` calls ``np.linalg.svd`` with
    full matrices on a (p·i, n_samples) matrix, allocating an n_samples² right factor
    (2.4 GB and 4.9 s at 12 000 samples, ~29 GB at 60 000). Only its first ``order``
    rows are used; the economy SVD gives the same numbers (checked in the tests).
    Imported lazily: ``nfoursid`` imports matplotlib and pandas.
    """
    from nfoursid.nfoursid import NFourSID
    from nfoursid.utils import Decomposition, Utils

    class _EconomyNFourSID(NFourSID):
        def subspace_identification(self):
            # as NFourSID.subspace_identification, with only the triangular factor of the
            # LQ factorisation computed (LAPACK geqrf, no orthogonal factor formed): the
            # same R, half the work and no (n_samples, 4 i) Q matrix in memory
            i = self.num_block_rows
            u_hankel = Utils.block_hankel_matrix(self.u_array, i)
            y_hankel = Utils.block_hankel_matrix(self.y_array, i)
            stacked = np.concatenate([u_hankel[:, i:], u_hankel[:, :-i], y_hankel[:, :-i],
                                      y_hankel[:, i:]])
            r = scipy.linalg.qr(stacked.T, mode="r", overwrite_a=True, check_finite=False)[0]
            r = r[:stacked.shape[0]].T
            y_rows, u_rows = self.y_dim * i, self.u_dim * i
            self.R32 = r[-y_rows:, u_rows:-y_rows]
            self.R22 = r[u_rows:-y_rows, u_rows:-y_rows]
            self.R32_decomposition = Utils.eigenvalue_decomposition(self.R32)

        def _get_observability_matrix_decomposition(self):
            u_hankel = Utils.block_hankel_matrix(self.u_array, self.num_block_rows)
            y_hankel = Utils.block_hankel_matrix(self.y_array, self.num_block_rows)
            u_and_y = np.concatenate([u_hankel, y_hankel])
            observability = self.R32 @ np.linalg.pinv(self.R22) @ u_and_y
            left, sv, right = np.linalg.svd(observability, full_matrices=False)
            r = self.x_dim
            return Decomposition(left[:, :r], np.diag(sv[:r]), right[:r, :])

    return NFourSID, _EconomyNFourSID


def _default_block_rows(order: int, n_outputs: int, sample_rate_hz: float) -> int:
    # a horizon of about 0.15 s (half a period at 3.3 Hz), and never fewer rows
    # than the shift-invariance step needs
    return max(int(round(0.15 * sample_rate_hz)), 2 * (int(np.ceil(order / n_outputs)) + 1))


def _min_samples(block_rows: int, n_inputs: int, n_outputs: int) -> int:
    # the LQ factorisation of the stacked Hankel matrices needs at least as many
    # columns (n_samples - 2 i + 1) as rows (2 i (m + p)), plus a margin of 2 i
    return 2 * block_rows * (n_inputs + n_outputs + 1) + 2 * block_rows


def _input_matrices_least_squares(A: np.ndarray, C: np.ndarray, u: np.ndarray,
                                  y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B and D (and an initial state) by linear least squares on the output, A, C given.

    ``y[k] = C A^k x0 + sum_{t<k} C A^(k-1-t) B u[t] + D u[k]`` is linear in
    ``(x0, vec B, vec D)``. The regressors of ``x0`` and of each entry of ``B`` are the
    responses of ``(A, C)`` to an initial state ``e_s`` and to ``e_s u_j``: all are
    propagated together as one ``(n, n + n m)`` matrix. When ``A`` has an unstable
    eigenvalue (spectral radius ``rho > 1``) only the first ``ln(1e6) / ln(rho)`` samples
    are used (at least ten per unknown), over which the regressors stay finite.
    """
    n_samples, m = u.shape
    p, n = C.shape
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if n else 0.0
    if rho > 1.0:
        # an unstable mode grows as rho^k: over a long record its regressors overflow.
        # Fit on the leading samples over which it grows by at most 1e6 (kept >= 10 n).
        n_fit = max(int(np.log(1e6) / np.log(rho)), 10 * (n + n * m + p * m))
        u, y = u[:n_fit], y[:n_fit]
        n_samples = u.shape[0]
    X = np.zeros((n, n + n * m))
    X[:, :n] = np.eye(n)
    states = np.empty((n_samples, n, n + n * m))
    # forcing[k][:, j n + s] = e_s u[k, j]
    forcing = np.einsum("kj,st->ksjt", u, np.eye(n)).reshape(n_samples, n, m * n)
    for k in range(n_samples):
        states[k] = X
        X = A @ X
        X[:, n:] += forcing[k]
    phi_state = np.einsum("pi,kij->kpj", C, states)                 # (N, p, n + n m)
    phi_d = np.einsum("kj,pq->kpjq", u, np.eye(p)).reshape(n_samples, p, m * p)
    phi = np.concatenate([phi_state, phi_d], axis=2).reshape(n_samples * p, -1)
    theta, *_ = np.linalg.lstsq(phi, y.reshape(-1), rcond=None)
    B = theta[n:n + n * m].reshape(m, n).T                            # column j = input j
    D = theta[n + n * m:].reshape(m, p).T
    return B, D


def _n4sid(us: np.ndarray, ys: np.ndarray, block_rows: int):
    """``nfoursid`` (economy SVD) after its subspace step, on scaled signals (N, m), (N, p)."""
    import pandas as pd

    _, economy = _nfoursid_class()
    m, p = us.shape[1], ys.shape[1]
    u_names = [f"u{j}" for j in range(m)]
    y_names = [f"y{j}" for j in range(p)]
    frame = pd.DataFrame(np.hstack([us, ys]), columns=u_names + y_names)
    n4sid = economy(frame, output_columns=y_names, input_columns=u_names, num_block_rows=block_rows)
    n4sid.subspace_identification()
    return n4sid


def _subspace_step(us: np.ndarray, ys: np.ndarray, block_rows: int):
    """Left singular vectors (p i, r) and singular values (r,) of the subspace step."""
    try:
        left, sv, _ = _n4sid(us, ys, block_rows).R32_decomposition
    except np.linalg.LinAlgError as exc:
        raise PilotdynError(f"u and y could not be identified by N4SID ({exc}).") from None
    return np.asarray(left), np.diag(np.asarray(sv))


def _shift_invariance(left: np.ndarray, sv: np.ndarray, order: int, p: int):
    """``A`` by shift invariance of ``Γ = U₁ S₁^½`` and ``C`` its first block row (scaled)."""
    gamma = left[:, :order] * np.sqrt(sv[:order])
    A = np.linalg.lstsq(gamma[:-p, :], gamma[p:, :], rcond=None)[0]
    return A, gamma[:p, :]


def identify_state_space(u, y, sample_rate_hz, order=4, block_rows=None, *,
                         remove_mean=True, method="observability") -> StateSpaceModel:
    """Identify a discrete-time state-space model from input/output samples by N4SID.

    The block-Hankel LQ factorisation and the SVD of the future-output / past-data
    block (``R32``) are those of the ``nfoursid`` package (N4SID with past inputs and
    outputs as instruments). The system matrices then come, by default
    (``method="observability"``), from the extended observability matrix
    ``Γ = U₁ S₁^½``: ``C`` its first block row, ``A`` by shift invariance, ``B`` and
    ``D`` (with an initial state) by linear least squares on the output, as in
    PO-MOESP (Verhaegen & Verdult 2007, ch. 9). ``method="state-sequence"`` uses
    ``nfoursid``'s own state-sequence regression instead; it is exact on noise-free
    data but biased with a coloured input and output noise (measured in
    ``docs/subspace.md``). Signals are centred (if ``remove_mean``) and scaled to unit
    standard deviation per channel; the scaling is undone in ``B``, ``C``, ``D``.

    Parameters
    ----------
    u : array_like of shape (n_samples,) or (n_samples, n_inputs)
        Input samples (e.g. seat heave, m, or seat acceleration, m/s²).
    y : array_like of shape (n_samples,) or (n_samples, n_outputs)
        Output samples at the same instants (e.g. collective rotation, rad).
    sample_rate_hz : float
        Uniform sample rate, Hz.
    order : int, default 4
        Number of states (4 for the paper's two-mode feedthrough model).
    block_rows : int, optional
        Number of block rows ``i`` of the Hankel matrices (past and future horizon,
        samples). Default ``max(round(0.15 s · sample_rate_hz), 2 (ceil(order /
        n_outputs) + 1))``: 30 at 200 Hz. It must be at least ``ceil(order /
        n_outputs) + 1``. The horizon ``block_rows / sample_rate_hz`` should cover
        about half a period of the slowest mode; for records sampled far above the
        band of interest, decimate first (cost grows as n_samples · block_rows²).
    remove_mean : bool, default True
        Subtract each channel's mean first; the model then relates deviations from
        the means (a constant offset, e.g. a sensor bias, is not modelled).
    method : {"observability", "state-sequence"}, default "observability"
        How the system matrices are obtained from the subspace step (see above).

    Returns
    -------
    StateSpaceModel
        With ``dt = 1 / sample_rate_hz``.

    Raises
    ------
    PilotdynError
        On a malformed argument: non-finite samples, mismatched lengths, ``order`` < 1,
        ``block_rows`` too small, a record too short for the Hankel matrices, a
        constant channel, or an unknown ``method``.
    """
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    order = _check_int(order, "order", 1)
    if method not in METHODS:
        raise PilotdynError(f"method must be one of {', '.join(METHODS)}, got {method!r}.")
    u = _check_signal(u, "u")
    y = _check_signal(y, "y")
    _check_same_length(u, y)
    u = u.reshape(u.shape[0], -1)
    y = y.reshape(y.shape[0], -1)
    n_samples, m = u.shape
    p = y.shape[1]
    min_rows = int(np.ceil(order / p)) + 1
    if block_rows is None:
        block_rows = _default_block_rows(order, p, fs)
    else:
        block_rows = _check_int(block_rows, "block_rows", 1)
        if block_rows < min_rows:
            raise PilotdynError(f"block_rows must be at least ceil(order / n_outputs) + 1 = "
                                f"{min_rows} for order {order}, got {block_rows}.")
    need = _min_samples(block_rows, m, p)
    if n_samples < need:
        raise PilotdynError(f"u and y are too short: {n_samples} samples given, at least "
                            f"{need} needed for block_rows={block_rows}.")
    if remove_mean:
        u = u - u.mean(axis=0)
        y = y - y.mean(axis=0)
    u_scale = u.std(axis=0)
    y_scale = y.std(axis=0)
    for name, scale in (("u", u_scale), ("y", y_scale)):
        if np.any(scale <= 1e-300) or np.any(~np.isfinite(scale)):
            col = int(np.argmin(scale))
            raise PilotdynError(f"{name} column {col} is constant, so it carries no information.")
    us = u / u_scale
    ys = y / y_scale

    try:
        if method == "state-sequence":
            n4sid = _n4sid(us, ys, block_rows)
            ss, _ = n4sid.system_identification(rank=order)
            A, Bs, Cs, Ds = (np.asarray(M, dtype=float) for M in (ss.a, ss.b, ss.c, ss.d))
        else:
            left, sv = _subspace_step(us, ys, block_rows)
            A, Cs = _shift_invariance(left, sv, order, p)
            Bs, Ds = _input_matrices_least_squares(A, Cs, us, ys)
    except np.linalg.LinAlgError as exc:
        raise PilotdynError(f"u and y could not be identified by N4SID ({exc}).") from None
    B = Bs / u_scale[None, :]
    C = Cs * y_scale[:, None]
    D = Ds * y_scale[:, None] / u_scale[None, :]
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise PilotdynError("u and y gave a non-finite N4SID model (is the input exciting?).")
    return StateSpaceModel(A, B, C, D, 1.0 / fs)


# ------------------------------------------------- order selection, decimation, modes

@dataclasses.dataclass(frozen=True, eq=False)
class ModalIdentification:
    """Modes of a record: N4SID model of an order chosen from the data, and its checks.

    Attributes
    ----------
    model : StateSpaceModel
        At the decimated sample rate ``sample_rate_hz``.
    order : int
        Number of states of ``model``.
    order_source : str
        ``"Hankel singular values"`` (largest gap) or ``"given"``.
    singular_values : ndarray of shape (n_sv,)
        Singular values of the subspace step (the Hankel singular values of the scaled
        data), divided by the largest.
    decimation : int
        Factor by which the record was decimated (1: not decimated).
    sample_rate_hz : float
        Hz, the model's sample rate (input rate / ``decimation``).
    block_rows : int
        Hankel block rows ``i`` used (horizon ``i / sample_rate_hz`` s).
    diagram : dict
        Stabilisation diagram: ``{order: tuple of Mode}`` for each order from 1 to
        ``max_order + 2`` (poles of ``A`` only).
    poles : tuple of Mode
        The poles of ``model``, sorted by frequency, each with its
        ``stable_across_orders`` check (and :attr:`~pilotdyn.model.linearization.Mode.unstable`).
    """

    model: StateSpaceModel
    order: int
    order_source: str
    singular_values: np.ndarray
    decimation: int
    sample_rate_hz: float
    block_rows: int
    diagram: dict
    poles: tuple

    def to_dict(self) -> dict:
        """JSON-serialisable summary: order and how it was chosen, the first 12 normalised
        singular values, decimation, rates, block rows and the poles with their flags."""
        return {"order": self.order, "order_source": self.order_source,
                "singular_values": [float(x) for x in self.singular_values[:12]],
                "decimation": self.decimation, "sample_rate_hz": self.sample_rate_hz,
                "block_rows": self.block_rows, "inputs": self.model.n_inputs,
                "poles": [p.to_dict() for p in self.poles]}


def decimation_factor(sample_rate_hz, f_max_hz, oversampling=4.0) -> int:
    """Largest decimation factor keeping ``oversampling · f_max_hz`` of sample rate.

    Parameters
    ----------
    sample_rate_hz : float
        Hz, the record's rate.
    f_max_hz : float
        Hz, upper edge of the band of interest (e.g. of the excitation).
    oversampling : float
        The decimated rate is at least this many times ``f_max_hz`` (4: the band ends at
        half the new Nyquist frequency, well inside the anti-alias filter's pass band).

    Returns
    -------
    int
        ``q ≥ 1`` whose prime factors are at most 7 (so that :func:`decimate_record`
        filters in stages of at most 7).
    """
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    f_max = check_positive(f_max_hz, "f_max_hz")
    q_max = int(np.floor(fs / (check_positive(oversampling, "oversampling") * f_max)))
    for q in range(max(q_max, 1), 0, -1):
        r = q
        for prime in (2, 3, 5, 7):
            while r % prime == 0:
                r //= prime
        if r == 1:
            return q
    return 1  # pragma: no cover (q = 1 always qualifies)


def decimate_record(x, factor: int) -> np.ndarray:
    """Anti-alias filter and downsample a record by ``factor`` (zero phase, in stages).

    Each stage of factor 2, 3, 5 or 7 applies ``scipy.signal.decimate`` with its FIR
    low-pass (Hamming window, order 20 × stage factor, cut-off at the new Nyquist
    frequency) without phase shift. The same filter on input and output leaves their
    relation unchanged below the cut-off.

    Parameters
    ----------
    x : array_like of shape (n_samples,) or (n_samples, n_channels)
        Samples, any unit.
    factor : int
        Decimation factor, prime factors at most 7 (:func:`decimation_factor`).

    Returns
    -------
    ndarray of shape (ceil(n_samples / factor),) or (ceil(n_samples / factor), n_channels)
    """
    x = _check_signal(x, "x")
    q = _check_int(factor, "factor", 1)
    stages = []
    for prime in (7, 5, 3, 2):
        while q % prime == 0:
            stages.append(prime)
            q //= prime
    if q != 1:
        raise PilotdynError(f"factor must have no prime factor above 7, got {factor}.")
    for stage in stages:
        if x.shape[0] <= 27 * stage:
            raise PilotdynError(f"x is too short ({x.shape[0]} samples) to decimate by {factor}.")
        x = scipy.signal.decimate(x, stage, ftype="fir", axis=0, zero_phase=True)
    return x


def select_order(singular_values, max_order: int) -> int:
    """Model order at the largest gap of the singular values: ``argmax σ_n / σ_{n+1}``.

    Parameters
    ----------
    singular_values : array_like of shape (n_sv,)
        Decreasing, positive (e.g. ``ModalIdentification.singular_values``).
    max_order : int
        Largest order considered (``< n_sv``).

    Returns
    -------
    int
        ``n`` in ``1 .. max_order``.
    """
    sv = _check_signal(singular_values, "singular_values", max_ndim=1)
    max_order = min(_check_int(max_order, "max_order", 1), sv.size - 1)
    if max_order < 1:
        raise PilotdynError("at least two singular values are needed to choose an order.")
    tiny = np.finfo(float).tiny
    gaps = np.log(np.maximum(sv[:max_order], tiny)) - np.log(np.maximum(sv[1:max_order + 1], tiny))
    return int(np.argmax(gaps)) + 1


def _matches(pole: Mode, others, tol_frequency: float, tol_damping: float) -> bool:
    return any(abs(o.frequency_hz - pole.frequency_hz) <= tol_frequency * max(pole.frequency_hz, 1e-12)
               and abs(o.damping_ratio - pole.damping_ratio) <= tol_damping for o in others)


def identify_modes(u, y, sample_rate_hz, *, f_max_hz=None, order=None, max_order=10,
                   block_rows=None, horizon_s=0.2, remove_mean=True, tol_frequency=0.01,
                   tol_damping=0.05) -> ModalIdentification:
    """Modes of a record by N4SID, with the order chosen from the data and checked.

    1. With ``f_max_hz``, the record is decimated (:func:`decimate_record`, factor
       :func:`decimation_factor`): the subspace step then sees the band of interest, its
       cost and memory drop by the factor, and a long record stays well conditioned.
    2. One subspace step (as :func:`identify_state_space`) gives the singular values;
       the order is the largest gap among orders 1 to ``max_order``
       (:func:`select_order`) unless ``order`` is given.
    3. Stabilisation diagram: the poles of ``A`` (shift invariance of the same
       observability matrix) at every order up to ``max_order + 2``; a pole of the chosen
       model is *stable across orders* when the models of the next two orders have one
       within ``tol_frequency`` (relative) and ``tol_damping``.
    4. ``B``, ``D`` of the chosen order by least squares, as :func:`identify_state_space`.

    Parameters
    ----------
    u : array_like of shape (n_samples,) or (n_samples, n_inputs)
        Input samples (e.g. seat acceleration of each excited axis, m/s²).
    y : array_like of shape (n_samples,) or (n_samples, n_outputs)
        Output samples (e.g. collective rotation, rad).
    sample_rate_hz : float
        Hz, uniform.
    f_max_hz : float, optional
        Hz, upper edge of the band of interest; decimate to at least 4 times it.
    order : int, optional
        Number of states; default chosen from the singular values.
    max_order : int
        Largest order the choice and the diagram consider (the diagram goes 2 beyond).
    block_rows : int, optional
        Hankel block rows; default ``round(horizon_s · rate)`` after decimation, at
        least ``ceil((max_order + 2) / n_outputs) + 1``; on a record too short for that,
        as many as it allows (and ``max_order`` lowered to match).
    horizon_s : float
        s, default horizon (0.2 s: a third of a period of a 1.7 Hz mode; 0.3 s let a
        spurious near-static real pole take the third state on 10 s records of the
        paper's cases, 0.1-0.2 s chose order 2 on all of them).
    remove_mean : bool
        Centre each channel first.
    tol_frequency, tol_damping : float
        Tolerances of the stabilisation check (relative; absolute).

    Returns
    -------
    ModalIdentification

    Raises
    ------
    PilotdynError
        As :func:`identify_state_space`, or when the record is too short.
    """
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    u = _check_signal(u, "u")
    y = _check_signal(y, "y")
    _check_same_length(u, y)
    u = u.reshape(u.shape[0], -1)
    y = y.reshape(y.shape[0], -1)
    max_order = _check_int(max_order, "max_order", 1)
    if order is not None:
        order = _check_int(order, "order", 1)
        max_order = max(max_order, order)
    q = 1 if f_max_hz is None else decimation_factor(fs, f_max_hz)
    if q > 1:
        u = decimate_record(u, q)
        y = decimate_record(y, q)
    fs_d = fs / q
    m, p = u.shape[1], y.shape[1]
    top = max_order + 2
    min_rows = int(np.ceil(top / p)) + 1
    if block_rows is None:
        block_rows = max(int(round(check_positive(horizon_s, "horizon_s") * fs_d)), min_rows)
        fits = u.shape[0] // (2 * (m + p + 2))           # the rows a short record allows
        if fits < block_rows:
            block_rows = max(fits, int(np.ceil(2 / p)) + 1)
            if order is None:
                max_order = max(1, min(max_order, p * (block_rows - 1) - 2))
            top = max_order + 2
    else:
        block_rows = _check_int(block_rows, "block_rows", min_rows)
    need = _min_samples(block_rows, m, p)
    if u.shape[0] < need:
        raise PilotdynError(f"u and y are too short: {u.shape[0]} samples after decimation by {q}, "
                            f"at least {need} needed for block_rows={block_rows}.")
    if remove_mean:
        u = u - u.mean(axis=0)
        y = y - y.mean(axis=0)
    u_scale, y_scale = u.std(axis=0), y.std(axis=0)
    for name, scale in (("u", u_scale), ("y", y_scale)):
        if np.any(scale <= 1e-300):
            raise PilotdynError(f"{name} column {int(np.argmin(scale))} is constant, so it carries "
                                f"no information.")
    us, ys = u / u_scale, y / y_scale
    left, sv = _subspace_step(us, ys, block_rows)
    sv_norm = sv / sv[0]
    top = min(top, sv.size - 1, p * (block_rows - 1))
    order_source = "given"
    if order is None:
        order = select_order(sv_norm, min(max_order, top))
        order_source = "Hankel singular values"
    diagram = {}
    for n in range(1, top + 1):
        A_n, _ = _shift_invariance(left, sv, n, p)
        diagram[n] = tuple(StateSpaceModel(A_n, np.zeros((n, m)), np.zeros((p, n)), np.zeros((p, m)),
                                           1.0 / fs_d).poles())
    A, Cs = _shift_invariance(left, sv, order, p)
    try:
        Bs, Ds = _input_matrices_least_squares(A, Cs, us, ys)
    except np.linalg.LinAlgError as exc:
        raise PilotdynError(f"u and y could not be identified by N4SID ({exc}).") from None
    B = Bs / u_scale[None, :]
    C = Cs * y_scale[:, None]
    D = Ds * y_scale[:, None] / u_scale[None, :]
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise PilotdynError("u and y gave a non-finite N4SID model (is the input exciting?).")
    model = StateSpaceModel(A, B, C, D, 1.0 / fs_d)
    higher = [diagram[n] for n in (order + 1, order + 2) if n in diagram]
    poles = tuple(pl._replace(stable_across_orders=bool(len(higher) == 2 and all(
                      _matches(pl, h, tol_frequency, tol_damping) for h in higher)))
                  for pl in model.poles())
    return ModalIdentification(model, order, order_source, sv_norm, q, fs_d, block_rows, diagram, poles)


# ------------------------------------------------------------------------ FRF and fit

def _default_nperseg(n_samples: int) -> int:
    # the largest power of two giving at least 4 non-overlapping segments
    if n_samples < 32:
        return n_samples
    return int(2 ** np.floor(np.log2(n_samples / 4)))


def frequency_response_h1(u, y, sample_rate_hz, nperseg=None) -> FrequencyResponseEstimate:
    """H1 (Welch) estimate of the frequency response from ``u`` to ``y``.

    ``H1 = S_uy / S_uu`` with Welch averaging (Hann window, 50 % overlap, per-segment
    mean removed; ``scipy.signal.csd`` and ``welch``). H1 is unbiased for noise on ``y``
    and biased low for noise on ``u``; trust it where the coherence is close to 1. With
    several inputs (``u`` of shape (n_samples, m)), the multiple-input H1
    ``H(f) = S_uu(f)⁻¹ S_uy(f)`` (Bendat & Piersol, ch. 7): one response per input with
    the other inputs' contributions removed, and the *multiple* coherence
    ``S_yu S_uu⁻¹ S_uy / S_yy`` (the fraction of the output's power the inputs explain
    linearly).

    Parameters
    ----------
    u : array_like of shape (n_samples,) or (n_samples, n_inputs)
        Input samples, input units.
    y : array_like of shape (n_samples,)
        Output samples, output units.
    sample_rate_hz : float
        Sample rate, Hz.
    nperseg : int, optional
        Segment length, samples; frequency resolution ``sample_rate_hz / nperseg``.
        Default: the largest power of two not above ``n_samples / 4``.

    Returns
    -------
    FrequencyResponseEstimate
        ``(frequency_hz, response, coherence)``: ``frequency_hz`` and ``coherence`` of
        shape (nperseg // 2 + 1,), ``response`` of that shape for a 1-D ``u``, else
        (nperseg // 2 + 1, n_inputs).

    Raises
    ------
    PilotdynError
        On non-finite or mismatched signals, a constant ``u``, or a bad ``nperseg``.
    """
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    u = _check_signal(u, "u")
    y = _check_signal(y, "y", max_ndim=1)
    _check_same_length(u, y)
    n_samples = u.shape[0]
    if nperseg is None:
        nperseg = _default_nperseg(n_samples)
    else:
        nperseg = _check_int(nperseg, "nperseg", 8)
    if nperseg > n_samples:
        raise PilotdynError(f"nperseg must not exceed the {n_samples} samples of u and y, "
                            f"got {nperseg}.")
    u2 = u.reshape(n_samples, -1)
    for j in range(u2.shape[1]):
        if np.ptp(u2[:, j]) == 0.0:
            name = "u" if u.ndim == 1 else f"u column {j}"
            raise PilotdynError(f"{name} is constant, so it carries no excitation.")
    kw = dict(fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend="constant")
    f, s_yy = scipy.signal.welch(y, **kw)
    m = u2.shape[1]
    s_uu = np.empty((f.size, m, m), dtype=complex)
    s_uy = np.empty((f.size, m), dtype=complex)
    for a in range(m):
        _, s_uy[:, a] = scipy.signal.csd(u2[:, a], y, **kw)          # conj(U_a) · Y
        for b in range(a, m):
            _, s_uu[:, a, b] = scipy.signal.csd(u2[:, a], u2[:, b], **kw)
            s_uu[:, b, a] = np.conj(s_uu[:, a, b])
    with np.errstate(divide="ignore", invalid="ignore"):
        if m == 1:
            H = s_uy[:, 0] / s_uu[:, 0, 0].real
            coh = np.abs(s_uy[:, 0]) ** 2 / (s_uu[:, 0, 0].real * s_yy)
        else:
            H = np.full((f.size, m), np.nan + 0j)
            ok = np.linalg.cond(s_uu) < 1e12
            H[ok] = np.linalg.solve(s_uu[ok], s_uy[ok][..., None])[..., 0]
            coh = np.real(np.einsum("fa,fa->f", np.conj(s_uy), H)) / s_yy
    coh = np.nan_to_num(np.clip(coh, 0.0, 1.0))
    return FrequencyResponseEstimate(f, H, coh)


def fit_percent(y_measured, y_model):
    """Normalised root-mean-square fit, ``100 · (1 − ‖y − ŷ‖ / ‖y − ȳ‖)``, percent.

    100 for a perfect model, 0 for one no better than the mean of ``y_measured``,
    negative for worse.

    Parameters
    ----------
    y_measured : array_like of shape (n_samples,) or (n_samples, n_channels)
        Reference signal ``y``.
    y_model : array_like, same shape as ``y_measured``
        Model signal ``ŷ``.

    Returns
    -------
    float or ndarray of shape (n_channels,)
        Per channel for 2-D input.

    Raises
    ------
    PilotdynError
        On mismatched shapes, non-finite values, or a constant ``y_measured``.
    """
    y = _check_signal(y_measured, "y_measured")
    yh = _check_signal(y_model, "y_model")
    if y.shape != yh.shape:
        raise PilotdynError(f"y_model must have the shape of y_measured {y.shape}, got {yh.shape}.")
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    if np.any(den == 0.0):
        raise PilotdynError("y_measured is constant, so the fit is undefined.")
    fit = 100.0 * (1.0 - np.linalg.norm(y - yh, axis=0) / den)
    return float(fit) if y.ndim == 1 else fit


# --------------------------------------------------------------------------- export

def state_space_to_dict(model: StateSpaceModel) -> dict:
    """JSON-serialisable description of ``model``.

    Parameters
    ----------
    model : StateSpaceModel

    Returns
    -------
    dict
        ``A``, ``B``, ``C``, ``D`` (nested lists), ``dt`` (s), ``sample_rate_hz``,
        ``poles`` (list of ``{frequency_hz, damping_ratio}``) and ``continuous``:
        ``{A, B, C, D}`` from :meth:`StateSpaceModel.to_continuous`, or ``None`` when the
        model has no real continuous equivalent.
    """
    if not isinstance(model, StateSpaceModel):
        raise PilotdynError(f"model must be a StateSpaceModel, got {type(model).__name__}.")
    try:
        cont = model.to_continuous()
        continuous = {k: np.asarray(v).tolist() for k, v in cont._asdict().items()}
    except PilotdynError:
        continuous = None
    return {
        "A": model.A.tolist(), "B": model.B.tolist(),
        "C": model.C.tolist(), "D": model.D.tolist(),
        "dt": model.dt,
        "sample_rate_hz": model.sample_rate_hz,
        "poles": [p.to_dict() for p in model.poles()],
        "continuous": continuous,
    }


def to_control(model: StateSpaceModel):
    """``control.StateSpace`` of ``model`` (discrete, ``dt`` = the sample time, s).

    Requires python-control (``pip install pilotdyn[control]``).

    Parameters
    ----------
    model : StateSpaceModel

    Returns
    -------
    control.StateSpace
    """
    if not isinstance(model, StateSpaceModel):
        raise PilotdynError(f"model must be a StateSpaceModel, got {type(model).__name__}.")
    try:
        import control
    except ImportError:
        raise ImportError("to_control needs python-control: pip install 'pilotdyn[control]'.") from None
    return control.ss(np.array(model.A), np.array(model.B), np.array(model.C),
                      np.array(model.D), model.dt)
