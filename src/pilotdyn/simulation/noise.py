"""Measurement-noise model: a constant random bias plus low-pass filtered random noise.

This is the noise of the paper's Section 4.4 ("Results with Noisy Measures"): two
signals are added to each measured channel, *a random bias* and *a low-pass filtered
random signal*. ``docs/noise.md`` documents the sizes: both are
scaled by a fraction ε of the channel's own RMS about its mean, σ; the bias is drawn
from N(0, (ε σ)²), the random part is rescaled so that its RMS is exactly ε σ, and the
low-pass cut-off is 5 Hz. Named levels: ``none`` (ε = 0), ``low`` (ε = 0.02),
``high`` (ε = 0.10).

The module works on plain arrays and knows nothing about files. Arrays are laid out
samples × components, in SI units (see ``docs/conventions.md``); the full description of
the model, with the formulas, is ``docs/noise.md``.

Two kinds of channel are handled:

* vector channels (positions, accelerations, angular velocities, angles), shape
  ``(n_samples,)`` or ``(n_samples, k)``: :func:`add_vector_noise`, the noise is added
  component by component, in the channel's own axes;
* orientation channels, unit quaternions ``w, x, y, z`` sensor-to-world, shape
  ``(n_samples, 4)``: :func:`add_orientation_noise`, the noise is a small rotation about
  the **world** axes applied on the left, ``q_noisy = q_err ⊗ q``.

:func:`apply_noise` applies independent noise to a mapping of named channels, each with
its own random stream derived from the seed and the channel name.

All randomness is passed in (a :class:`numpy.random.Generator` or an integer seed);
there is no unseeded draw anywhere.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import KW_ONLY, asdict, dataclass, replace

import numpy as np
from scipy import signal as _sps

from ..checks import check_positive
from ..errors import PilotdynError

__all__ = [
    "NoiseLevel",
    "resolve_noise_level",
    "NoiseSpec",
    "AppliedNoise",
    "add_vector_noise",
    "add_orientation_noise",
    "orientation_deviation",
    "apply_noise",
    "channel_rng",
    "FILTER_ORDER",
    "DEFAULT_CUTOFF_HZ",
]

#: Order of the Butterworth low-pass prototype. The filter runs forward and backward
#: (:func:`scipy.signal.sosfiltfilt`), so the magnitude response of the applied filter is
#: ``1 / (1 + (f / f_c)**(2 * FILTER_ORDER))``: −6 dB at the cut-off, zero phase.
FILTER_ORDER = 4

#: Default low-pass cut-off of the random part, Hz (``docs/noise.md``).
DEFAULT_CUTOFF_HZ = 5.0

# Extra white-noise samples generated on each side of the record, as a multiple of
# sample_rate_hz / cutoff_hz (i.e. cut-off periods), and thrown away after filtering,
# so that the kept part carries no start or end transient of the filter.
_MARGIN_CUTOFF_PERIODS = 4.0

# A component whose σ is at most this fraction of its largest magnitude is treated as
# constant (σ = 0) and gets no noise: it is rounding, not signal.
_CONSTANT_RTOL = 1e-12

# Accepted deviation of an input quaternion's norm from 1.
_UNIT_NORM_TOL = 1e-6


class NoiseLevel(enum.Enum):
    """Named measurement-noise levels (``docs/noise.md``, paper Section 4.4).

    The value is ε, the noise size as a fraction of each channel's RMS about its mean.
    """

    NONE = 0.0
    LOW = 0.02
    HIGH = 0.10

    @property
    def epsilon(self) -> float:
        """ε of the level, dimensionless."""
        return float(self.value)

    @property
    def label(self) -> str:
        """The level's name as written in scenarios and on the command line."""
        return self.name.lower()


_LEVEL_NAMES = {level.label: level for level in NoiseLevel}


def resolve_noise_level(level: NoiseLevel | str | float) -> float:
    """Return ε for a named noise level or a value given directly.

    Parameters
    ----------
    level : NoiseLevel, str or float
        ``"none"`` (ε = 0), ``"low"`` (ε = 0.02), ``"high"`` (ε = 0.10) — names are
        case-insensitive —, a :class:`NoiseLevel`, or ε itself as a finite real
        number ≥ 0 (dimensionless, a fraction of the channel's RMS about its mean).

    Returns
    -------
    float
        ε, dimensionless, ≥ 0.

    Raises
    ------
    PilotdynError
        If the name is unknown or the number is negative, NaN or infinite.
    """
    if isinstance(level, NoiseLevel):
        return level.epsilon
    if isinstance(level, str):
        key = level.strip().lower()
        if key not in _LEVEL_NAMES:
            names = ", ".join(repr(n) for n in _LEVEL_NAMES)
            raise PilotdynError(
                f"noise level {level!r} is unknown; expected one of {names} or a number >= 0.")
        return _LEVEL_NAMES[key].epsilon
    if isinstance(level, bool) or not isinstance(level, numbers.Real):
        raise PilotdynError(
            f"noise level must be a level name or a number >= 0, got {type(level).__name__} "
            f"{level!r}.")
    eps = float(level)
    if not math.isfinite(eps) or eps < 0.0:
        raise PilotdynError(f"noise level epsilon must be a finite number >= 0, got {eps!r}.")
    return eps


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise PilotdynError(f"noise seed must be an integer >= 0, got {seed!r}.")
    return int(seed)


@dataclass(frozen=True)
class NoiseSpec:
    """What noise to apply to an experiment's channels.

    Parameters
    ----------
    epsilon : float or str or NoiseLevel
        ε, dimensionless: bias standard deviation and random-part RMS as a fraction of
        each channel's RMS about its mean. A level name (``"none"``, ``"low"``,
        ``"high"``) is resolved by :func:`resolve_noise_level`; the stored value is
        always the float ε.
    cutoff_hz : float, keyword-only, default 5.0
        Low-pass cut-off of the random part, Hz (−6 dB point of the zero-phase filter).
    seed : int, keyword-only, required
        Root seed (≥ 0) from which each channel's random stream is derived
        (:func:`channel_rng`). There is no default: every draw is seeded.

    Examples
    --------
    >>> NoiseSpec("low", seed=7).epsilon
    0.02
    """

    epsilon: float
    _: KW_ONLY
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    seed: int

    def __post_init__(self):
        object.__setattr__(self, "epsilon", resolve_noise_level(self.epsilon))
        object.__setattr__(self, "cutoff_hz", check_positive(self.cutoff_hz, "cutoff_hz"))
        object.__setattr__(self, "seed", _check_seed(self.seed))


@dataclass(frozen=True)
class AppliedNoise:
    """Record of the noise actually added to one channel.

    All per-component tuples have one entry per component of the channel (1 for an
    ``(n_samples,)`` channel, 3 for an orientation, whose components are the world X,
    Y, Z axes of the error rotation vector).

    Attributes
    ----------
    kind : str
        ``"vector"`` or ``"orientation"``.
    epsilon : float
        ε used, dimensionless.
    cutoff_hz : float
        Low-pass cut-off of the random part, Hz.
    filter_order : int
        Order of the Butterworth prototype, applied forward and backward.
    sample_rate_hz : float
        Sample rate of the channel, Hz.
    sigma : tuple of float
        σ per component: the channel's RMS about its mean, in the channel's unit (rad
        about the world axes for an orientation, see :func:`add_orientation_noise`).
    bias : tuple of float
        Constant bias added per component, channel unit (rad for an orientation).
    random_rms : tuple of float
        Achieved RMS of the random part per component, channel unit; equals
        ``epsilon * sigma`` to rounding.
    seed : int or None
        Seed of the stream: the root seed for :func:`apply_noise`, the integer passed
        as ``rng`` to the ``add_*`` functions, ``None`` when a Generator was passed.
    channel : str or None
        Channel name (:func:`apply_noise`), ``None`` otherwise.
    """

    kind: str
    epsilon: float
    cutoff_hz: float
    filter_order: int
    sample_rate_hz: float
    sigma: tuple[float, ...]
    bias: tuple[float, ...]
    random_rms: tuple[float, ...]
    seed: int | None = None
    channel: str | None = None

    def as_dict(self) -> dict:
        """The record as plain Python types (lists for tuples), for JSON or HDF5 attributes."""
        out = asdict(self)
        for key in ("sigma", "bias", "random_rms"):
            out[key] = list(out[key])
        return out


# --------------------------------------------------------------------------- helpers


def _as_generator(rng, name: str) -> tuple[np.random.Generator, int | None]:
    if isinstance(rng, np.random.Generator):
        return rng, None
    if rng is None:
        raise PilotdynError(
            f"rng for {name} must be a numpy Generator or an integer seed; unseeded draws "
            "are not allowed.")
    seed = _check_seed(rng)
    return np.random.default_rng(seed), seed


def _check_cutoff(cutoff_hz, sample_rate_hz: float) -> float:
    cutoff_hz = check_positive(cutoff_hz, "cutoff_hz")
    if cutoff_hz >= 0.5 * sample_rate_hz:
        raise PilotdynError(
            f"cutoff_hz must be below the Nyquist frequency {0.5 * sample_rate_hz:g} Hz, "
            f"got {cutoff_hz:g} Hz.")
    return cutoff_hz


def _as_real_array(x, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged input and the like
        raise PilotdynError(f"{name} is not a numeric array ({exc}).") from None
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise PilotdynError(f"{name} must be a real numeric array, got dtype {arr.dtype}.")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise PilotdynError(
            f"{name} contains a non-finite value (NaN or infinity) at index {tuple(bad.tolist())}.")
    return arr


def _rms_about_mean(x: np.ndarray) -> np.ndarray:
    """RMS about the mean per column of an ``(n, k)`` array, with rounding → 0."""
    sigma = np.sqrt(np.mean((x - x.mean(axis=0)) ** 2, axis=0))
    scale = np.max(np.abs(x), axis=0)
    return np.where(sigma <= _CONSTANT_RTOL * scale, 0.0, sigma)


@functools.lru_cache(maxsize=32)
def _lowpass_design(cutoff_hz: float, sample_rate_hz: float) -> np.ndarray:
    sos = _sps.butter(FILTER_ORDER, cutoff_hz, btype="lowpass", output="sos", fs=sample_rate_hz)
    sos.setflags(write=False)
    return sos


def _lowpass_sos(cutoff_hz: float, sample_rate_hz: float) -> np.ndarray:
    """The Butterworth low-pass of the random parts (second-order sections, a copy), designed
    once per cut-off and sample rate: every channel of a record, and every record of a study,
    uses the same one."""
    return _lowpass_design(cutoff_hz, sample_rate_hz).copy()


def _bias_and_random(sigma: np.ndarray, epsilon: float, n_samples: int,
                     sample_rate_hz: float, cutoff_hz: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw the bias ``(k,)`` and the random part ``(n, k)`` for per-column σ ``(k,)``.

    Draw order (part of the reproducibility contract): ``k`` standard normals for the
    bias, then ``(n + 2 m, k)`` standard normals for the white noise, ``m`` the margin.
    """
    k = sigma.shape[0]
    target = epsilon * sigma
    bias = target * rng.standard_normal(k)
    margin = int(math.ceil(_MARGIN_CUTOFF_PERIODS * sample_rate_hz / cutoff_hz))
    white = rng.standard_normal((n_samples + 2 * margin, k))
    sos = _lowpass_sos(float(cutoff_hz), float(sample_rate_hz))
    coloured = _sps.sosfiltfilt(sos, white, axis=0)[margin:margin + n_samples]
    coloured = coloured - coloured.mean(axis=0)
    raw_rms = np.sqrt(np.mean(coloured ** 2, axis=0))
    gain = np.divide(target, raw_rms, out=np.zeros_like(target), where=raw_rms > 0.0)
    random = coloured * gain
    achieved = np.sqrt(np.mean(random ** 2, axis=0))
    return bias, random, achieved


# --------------------------------------------------------------------------- vectors


def add_vector_noise(signal, epsilon, sample_rate_hz: float, rng, cutoff_hz: float = DEFAULT_CUTOFF_HZ,
                     *, name: str = "signal") -> tuple[np.ndarray, AppliedNoise]:
    """Add a constant random bias and low-pass random noise to each component.

    For component ``j`` with samples ``x_j`` (``n`` of them)::

        σ_j      = sqrt(mean((x_j - mean(x_j))**2))          RMS about the mean
        b_j      ~ N(0, (ε σ_j)**2)                           constant bias
        r_j      = LP(w_j) - mean(LP(w_j)), rescaled so that sqrt(mean(r_j**2)) = ε σ_j
        noisy_j  = x_j + b_j + r_j

    ``w_j`` is white standard Gaussian noise, ``LP`` a Butterworth low-pass of order
    :data:`FILTER_ORDER` at ``cutoff_hz`` run forward and backward
    (:func:`scipy.signal.sosfiltfilt`, zero phase). The white noise is generated with a
    margin of ``ceil(4 * sample_rate_hz / cutoff_hz)`` samples on each side, discarded
    after filtering, so the record has no filter transient. A component with σ = 0
    (constant, to 1e-12 of its magnitude) gets no noise.

    Parameters
    ----------
    signal : array_like of shape (n_samples,) or (n_samples, k)
        The exact channel, any unit, in its own axes (e.g. m in world axes for a
        position, m/s² in sensor axes for a specific force). ``n_samples >= 2``.
    epsilon : float or str or NoiseLevel
        ε, dimensionless, or a level name (:func:`resolve_noise_level`).
    sample_rate_hz : float
        Sample rate of ``signal``, Hz.
    rng : numpy.random.Generator or int
        Source of randomness, or a seed for :func:`numpy.random.default_rng`. ``None``
        is refused (no unseeded draws). With ε = 0 no number is drawn.
    cutoff_hz : float, default 5.0
        Cut-off of the random part, Hz, below the Nyquist frequency.
    name : str, keyword-only, default "signal"
        Name used in error messages (e.g. the channel name).

    Returns
    -------
    noisy : ndarray, same shape as ``signal``
        ``signal + bias + random``, float64, same unit and axes as ``signal``.
    applied : AppliedNoise
        ``kind="vector"``, with σ, bias and achieved random RMS per component.

    Raises
    ------
    PilotdynError
        Bad ε, sample rate, cut-off, rng, a non-finite sample or a wrong shape.
    """
    x = _as_real_array(signal, name)
    if x.ndim not in (1, 2):
        raise PilotdynError(
            f"{name} must have shape (n_samples,) or (n_samples, k), got {x.shape}.")
    if x.shape[0] < 2 or (x.ndim == 2 and x.shape[1] < 1):
        raise PilotdynError(f"{name} needs at least 2 samples and 1 component, got shape {x.shape}.")
    eps = resolve_noise_level(epsilon)
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    fc = _check_cutoff(cutoff_hz, fs)
    gen, seed = _as_generator(rng, name)

    x2 = x.reshape(x.shape[0], -1)
    sigma = _rms_about_mean(x2)
    k = x2.shape[1]
    if eps == 0.0:
        bias = np.zeros(k)
        achieved = np.zeros(k)
        noisy = x.copy()
    else:
        bias, random, achieved = _bias_and_random(sigma, eps, x2.shape[0], fs, fc, gen)
        noisy = (x2 + bias + random).reshape(x.shape)
    applied = AppliedNoise(kind="vector", epsilon=eps, cutoff_hz=fc, filter_order=FILTER_ORDER,
                           sample_rate_hz=fs, sigma=tuple(sigma.tolist()),
                           bias=tuple(bias.tolist()), random_rms=tuple(achieved.tolist()),
                           seed=seed)
    return noisy, applied


# --------------------------------------------------------------------------- quaternions


def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` of ``(..., 4)`` arrays, scalar first."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation vectors ``(..., 3)`` (rad), scalar first, w ≥ 0 for |θ| ≤ π."""
    theta = np.linalg.norm(rotvec, axis=-1)
    half = 0.5 * theta
    # sin(θ/2)/θ, with its series near 0
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    s = np.where(small, 0.5 - theta ** 2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half)[..., None], s[..., None] * rotvec], axis=-1)


def _quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector ``(..., 3)`` (rad, angle in [0, π]) of unit quaternions ``(..., 4)``."""
    q = np.where(q[..., :1] < 0.0, -q, q)
    w = q[..., 0]
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(n, w)
    small = n < 1e-9
    scale = np.where(small, 2.0 / np.where(w > 0.0, w, 1.0), theta / np.where(small, 1.0, n))
    return scale[..., None] * v


def _mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Mean orientation: principal eigenvector of ``Σ q qᵀ`` (Markley et al. 2007), sign-free."""
    m = q.T @ q
    _, vecs = np.linalg.eigh(m)
    mean = vecs[:, -1]
    return mean if mean[0] >= 0.0 else -mean


def _sign_continuous(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Put each ``q[i]`` in the hemisphere of ``reference[i]``, then remove any remaining flip."""
    q = np.where(np.sum(q * reference, axis=1, keepdims=True) < 0.0, -q, q)
    dots = np.sum(q[1:] * q[:-1], axis=1)
    flips = np.concatenate([[1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))])
    return q * flips[:, None]


def orientation_deviation(quaternions: np.ndarray) -> np.ndarray:
    """Deviation of each orientation from the record's mean orientation, as a rotation vector
    in world axes: ``δ_i = Log(q_i ⊗ q̄*)``, so that ``q_i = Exp(δ_i) ⊗ q̄``, ``q̄`` the principal
    eigenvector of ``Σ q_i q_iᵀ`` (Markley et al. 2007; the sign of each ``q_i`` is irrelevant).
    The σ of :func:`add_orientation_noise` is the RMS about the mean of ``δ``.

    Parameters
    ----------
    quaternions : ndarray of shape (n, 4)
        Unit quaternions ``w, x, y, z``, sensor to world.

    Returns
    -------
    ndarray of shape (n, 3)
        rad, world axes.
    """
    q = np.asarray(quaternions, dtype=float)
    qbar = _mean_quaternion(q)
    return _quat_log(_quat_mul(q, _quat_conj(qbar)[None, :]))


def add_orientation_noise(quaternions, epsilon, sample_rate_hz: float, rng,
                          cutoff_hz: float = DEFAULT_CUTOFF_HZ, *,
                          name: str = "quaternions") -> tuple[np.ndarray, AppliedNoise]:
    """Perturb an orientation record by a small random rotation about the world axes.

    Let ``q_i`` be the sensor-to-world quaternions and ``q̄`` their mean orientation
    (principal eigenvector of ``Σ q_i q_iᵀ``, which ignores the sign of each ``q_i``).
    The deviation of each sample from the mean, as a rotation vector in **world axes**,
    is ``δ_i = Log(q_i ⊗ q̄*)`` (rad, so that ``q_i = Exp(δ_i) ⊗ q̄``), and::

        σ_j    = RMS about its mean of δ_ij over the samples, j = world X, Y, Z   (rad)
        e_i    = b + r_i          bias and random part exactly as in add_vector_noise
        q_noisy_i = Exp(e_i) ⊗ q_i

    The error rotation multiplies on the **left**: it is a rotation about the world
    axes, applied after the sensor-to-world rotation (``R_noisy = R_err R``); a sensor
    vector ``v_s`` is seen in the world as ``R_err (R v_s)``. The error angle of sample
    ``i`` is ``|e_i|`` and its mean square is ``Σ_j (b_j² + (ε σ_j)²)`` exactly (the
    random part has zero mean).

    The output is renormalised to unit norm, each sample is put in the hemisphere of the
    corresponding input sample, and any remaining sign flip between consecutive samples
    is removed, so the output is sign-continuous.

    Parameters
    ----------
    quaternions : array_like of shape (n_samples, 4)
        Unit quaternions ``w, x, y, z``, sensor to world; norms must be 1 within 1e-6
        (they are renormalised). ``n_samples >= 2``.
    epsilon : float or str or NoiseLevel
        ε, dimensionless, or a level name (:func:`resolve_noise_level`).
    sample_rate_hz : float
        Sample rate, Hz.
    rng : numpy.random.Generator or int
        Source of randomness, or a seed. ``None`` is refused. With ε = 0 no number is
        drawn.
    cutoff_hz : float, default 5.0
        Cut-off of the random part of the error rotation vector, Hz.
    name : str, keyword-only, default "quaternions"
        Name used in error messages.

    Returns
    -------
    noisy : ndarray of shape (n_samples, 4)
        Unit quaternions ``w, x, y, z``, sensor to world, float64 (a copy of the
        renormalised input when ε = 0).
    applied : AppliedNoise
        ``kind="orientation"``; ``sigma``, ``bias`` and ``random_rms`` are per world
        axis X, Y, Z, in rad.

    Raises
    ------
    PilotdynError
        Bad ε, sample rate, cut-off, rng, a non-finite sample, a wrong shape or a
        quaternion that is not of unit norm.
    """
    q = _as_real_array(quaternions, name)
    if q.ndim != 2 or q.shape[1] != 4:
        raise PilotdynError(f"{name} must have shape (n_samples, 4) (w, x, y, z), got {q.shape}.")
    if q.shape[0] < 2:
        raise PilotdynError(f"{name} needs at least 2 samples, got {q.shape[0]}.")
    norms = np.linalg.norm(q, axis=1)
    worst = int(np.argmax(np.abs(norms - 1.0)))
    if abs(norms[worst] - 1.0) > _UNIT_NORM_TOL:
        raise PilotdynError(
            f"{name} must be unit quaternions; sample {worst} has norm {norms[worst]:.9g}.")
    eps = resolve_noise_level(epsilon)
    fs = check_positive(sample_rate_hz, "sample_rate_hz")
    fc = _check_cutoff(cutoff_hz, fs)
    gen, seed = _as_generator(rng, name)

    q = q / norms[:, None]
    deviation = orientation_deviation(q)                 # (n, 3) rad, world axes
    sigma = _rms_about_mean(deviation)
    if eps == 0.0:
        bias = np.zeros(3)
        achieved = np.zeros(3)
        noisy = q.copy()
    else:
        bias, random, achieved = _bias_and_random(sigma, eps, q.shape[0], fs, fc, gen)
        q_err = _quat_exp(bias + random)
        noisy = _quat_mul(q_err, q)
        noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
        noisy = _sign_continuous(noisy, q)
    applied = AppliedNoise(kind="orientation", epsilon=eps, cutoff_hz=fc,
                           filter_order=FILTER_ORDER, sample_rate_hz=fs,
                           sigma=tuple(sigma.tolist()), bias=tuple(bias.tolist()),
                           random_rms=tuple(achieved.tolist()), seed=seed)
    return noisy, applied


# --------------------------------------------------------------------------- channels


def _name_spawn_key(channel: str) -> tuple[int, ...]:
    digest = hashlib.sha256(channel.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[i:i + 4], "big") for i in range(0, 32, 4))


def channel_rng(seed: int, channel: str) -> np.random.Generator:
    """Random stream of one named channel, independent of the other channels.

    The stream is ``default_rng(SeedSequence(entropy=seed, spawn_key=key))`` where
    ``key`` is the SHA-256 digest of the UTF-8 channel name read as eight big-endian
    32-bit words. It depends only on the seed and the name, never on which other
    channels exist or in which order they come, and it does not depend on Python's
    (salted) ``hash``.

    Parameters
    ----------
    seed : int
        Root seed, ≥ 0.
    channel : str
        Channel name, e.g. ``"imu/forearm/position"``.

    Returns
    -------
    numpy.random.Generator
    """
    seed = _check_seed(seed)
    if not isinstance(channel, str):
        raise PilotdynError(f"channel name must be a string, got {channel!r}.")
    return np.random.default_rng(np.random.SeedSequence(entropy=seed,
                                                        spawn_key=_name_spawn_key(channel)))


def apply_noise(channels: Mapping[str, np.ndarray], spec: NoiseSpec, sample_rate_hz: float,
                orientation_channels: Iterable[str] | None = None,
                ) -> tuple[dict[str, np.ndarray], dict[str, AppliedNoise]]:
    """Apply independent noise to each named channel.

    Each channel gets its own stream :func:`channel_rng` ``(spec.seed, name)``, so the
    noise of a channel depends only on the seed, its name and its own data: adding,
    removing or reordering other channels does not change it.

    Parameters
    ----------
    channels : mapping of str to array_like
        Exact channels, by name (the HDF5 dataset names of ``docs/experiment-file.md``, e.g.
        ``"imu/forearm/position"``), each ``(n_samples,)``, ``(n_samples, k)`` or, for
        orientations, ``(n_samples, 4)`` quaternions ``w, x, y, z`` sensor to world.
        Only the channels to be made noisy are passed; ``"time"`` is refused.
    spec : NoiseSpec
        ε, cut-off and root seed.
    sample_rate_hz : float
        Common sample rate of the channels, Hz.
    orientation_channels : iterable of str, optional
        Names to treat as orientations (:func:`add_orientation_noise`). By default the
        channels whose last path element is ``"orientation"``. Every name given must be
        in ``channels``.

    Returns
    -------
    noisy : dict of str to ndarray
        Noisy channels, same keys (same order), shapes and units as ``channels``.
    applied : dict of str to AppliedNoise
        The record of each channel, with ``seed = spec.seed`` and ``channel`` set.

    Raises
    ------
    PilotdynError
        A bad spec, a channel ``"time"``, an unknown orientation channel name, or any
        error of :func:`add_vector_noise` / :func:`add_orientation_noise`, naming the
        channel.
    """
    if not isinstance(spec, NoiseSpec):
        raise PilotdynError(f"spec must be a NoiseSpec, got {type(spec).__name__}.")
    if not isinstance(channels, Mapping):
        raise PilotdynError(f"channels must be a mapping of names to arrays, got "
                            f"{type(channels).__name__}.")
    for channel in channels:
        if not isinstance(channel, str):
            raise PilotdynError(f"channel name must be a string, got {channel!r}.")
    if "time" in channels:
        raise PilotdynError("channel 'time' cannot carry measurement noise; pass only measured channels.")
    if orientation_channels is None:
        orientations = {c for c in channels if c.rsplit("/", 1)[-1] == "orientation"}
    else:
        if isinstance(orientation_channels, str):
            orientation_channels = [orientation_channels]
        orientations = set(orientation_channels)
        missing = sorted(orientations - set(channels))
        if missing:
            raise PilotdynError(f"orientation channel {missing[0]!r} is not among the channels.")

    noisy: dict[str, np.ndarray] = {}
    applied: dict[str, AppliedNoise] = {}
    for channel, data in channels.items():   # loop over channels, not samples
        gen = channel_rng(spec.seed, channel)
        label = f"channel {channel!r}"
        add = add_orientation_noise if channel in orientations else add_vector_noise
        out, record = add(data, spec.epsilon, sample_rate_hz, gen, spec.cutoff_hz, name=label)
        noisy[channel] = out
        applied[channel] = replace(record, seed=spec.seed, channel=channel)
    return noisy, applied
