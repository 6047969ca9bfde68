"""Seat motion played by the shaker (paper Section 4.1.1, Figs. 6-7; ``docs/scenario.md``, ``[excitation]``).

The seat displacement of each excited axis is band-limited random noise: random Gaussian
Fourier coefficients on the harmonics of the record length, shaped by the magnitude of a
Butterworth band-pass (default 0.2 to 10 Hz, order 6, zero phase), so that the stroke stays
bounded. It is a trigonometric polynomial, so displacement, velocity and acceleration are
exact and mutually consistent at any instant, and it is evaluated on uniform grids by an
inverse FFT. A quintic smooth-step ramp ``w(t)`` multiplies the displacement during the
start-up (``x = w d``, ``ẋ = ẇ d + w ḋ``, ``ẍ = ẅ d + 2 ẇ ḋ + w d̈``). The stationary
acceleration of each axis is scaled to the requested RMS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..errors import ScenarioError

__all__ = ["SeatExcitation", "SeatMotion", "seat_motion"]

AXES = {"z": (2,), "xyz": (0, 1, 2), "x": (0,), "y": (1,), "xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


@dataclass(frozen=True)
class SeatExcitation:
    """Settings of the seat excitation.

    Attributes
    ----------
    axes : {'z', 'xyz', 'x', 'y', 'xy', 'xz', 'yz'}
        The excited translations (independent draws): heave only, all three, or another subset.
    rms_acceleration : float
        m/s^2, RMS of each excited axis's acceleration after the ramp (times its weight).
    band : (float, float)
        Hz, band-pass edges of the displacement.
    order : int
        Order of the Butterworth band-pass whose magnitude shapes the spectrum.
    ramp : float
        s, duration of the smooth start-up.
    seed : int
        Seed of the random draw.
    weights : (float, float, float)
        Per axis x, y, z, in [0, 1]: the fraction of ``rms_acceleration`` that axis gets (the
        rig's amplitude is never exceeded); default 1 for every excited axis. ``pilotdyn
        design`` chooses them.
    """

    axes: str = "z"
    rms_acceleration: float = 1.0
    band: tuple = (0.2, 10.0)
    order: int = 6
    ramp: float = 1.0
    seed: int = 0
    weights: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if self.axes not in AXES:
            raise ScenarioError(f"excitation.axes must be one of {', '.join(repr(a) for a in AXES)}, got {self.axes!r}")
        w = tuple(float(x) for x in self.weights)
        if len(w) != 3 or not all(np.isfinite(x) and 0.0 <= x <= 1.0 for x in w):
            raise ScenarioError(f"excitation.weights must be 3 numbers in [0, 1] (x, y, z), got {self.weights!r}")
        if not any(w[i] > 0 for i in AXES[self.axes]):
            raise ScenarioError(f"excitation.weights {list(w)} leave every excited axis ({self.axes}) at zero")
        object.__setattr__(self, "weights", w)
        if not np.isfinite(self.rms_acceleration) or self.rms_acceleration <= 0:
            raise ScenarioError(f"excitation.rms_acceleration must be positive, got {self.rms_acceleration}")
        lo, hi = (float(b) for b in self.band)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
            raise ScenarioError(f"excitation.band must be two increasing positive frequencies, got {self.band}")
        object.__setattr__(self, "band", (lo, hi))
        if int(self.order) != self.order or self.order < 1:
            raise ScenarioError(f"excitation.order must be a positive integer, got {self.order}")
        if not np.isfinite(self.ramp) or self.ramp < 0:
            raise ScenarioError(f"excitation.ramp must be non-negative, got {self.ramp}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ScenarioError(f"excitation.seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class SeatMotion:
    """Seat translation sampled on a uniform grid, world axes.

    Attributes
    ----------
    time : ndarray of shape (n,)
        s.
    position, velocity, acceleration : ndarray of shape (n, 3)
        m, m/s, m/s^2 of the seat reference point relative to its initial position.
    """

    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _smoothstep(t: np.ndarray, ramp: float):
    if ramp == 0.0:
        one = np.ones_like(t)
        return one, 0 * t, 0 * t
    s = np.clip(t / ramp, 0.0, 1.0)
    inside = (t > 0) & (t < ramp)
    w = s**3 * (10 - 15 * s + 6 * s**2)
    dw = np.where(inside, 30 * s**2 * (1 - s) ** 2 / ramp, 0.0)
    ddw = np.where(inside, 60 * s * (1 - s) * (1 - 2 * s) / ramp**2, 0.0)
    return w, dw, ddw


def seat_motion(excitation: SeatExcitation, duration: float, step: float) -> SeatMotion:
    """Seat displacement, velocity and acceleration on ``t = 0, step, ..., duration``.

    Parameters
    ----------
    excitation : SeatExcitation
    duration : float
        s, record length (also the period of the underlying trigonometric polynomial).
    step : float
        s, grid spacing; ``duration / step`` must be an integer (to 1e-9).

    Returns
    -------
    SeatMotion
        ``n = duration / step + 1`` samples.
    """
    n = duration / step
    if abs(n - round(n)) > 1e-9 * max(n, 1):
        raise ScenarioError(f"duration {duration} s is not a multiple of the step {step} s")
    n = int(round(n))
    if n < 4:
        raise ScenarioError(f"duration {duration} s is too short for the step {step} s")
    rng = np.random.default_rng(excitation.seed)
    lo, hi = excitation.band
    # harmonics of the record length up to 4x the upper band edge: the draw depends only on
    # the seed, the duration and the band, not on the grid it is evaluated on
    n_harm = int(np.floor(4.0 * hi * duration))
    freqs = np.arange(n_harm + 1) / duration
    if freqs[-1] >= 0.5 / step:
        raise ScenarioError(f"step {step} s is too coarse for the excitation band (up to {4 * hi} Hz)")
    b, a = signal.butter(excitation.order, [2 * np.pi * lo, 2 * np.pi * hi], btype="bandpass",
                         analog=True)
    _, h = signal.freqs(b, a, worN=2 * np.pi * freqs)
    shape = np.abs(h)
    shape[0] = 0.0
    omega = 2 * np.pi * freqs
    t = np.arange(n + 1) * step
    w, dw, ddw = _smoothstep(t, excitation.ramp)
    pos = np.zeros((n + 1, 3))
    vel = np.zeros((n + 1, 3))
    acc = np.zeros((n + 1, 3))
    n_rfft = n // 2 + 1
    for axis in range(3):
        coeff = shape * (rng.standard_normal(freqs.size) + 1j * rng.standard_normal(freqs.size))
        if axis not in AXES[excitation.axes]:
            continue
        series = []
        for factor in (1.0, 1j * omega, -(omega**2)):
            full = np.zeros(n_rfft, dtype=complex)
            full[: freqs.size] = factor * coeff
            series.append(np.fft.irfft(full, n) * n)
        d, dd, ddd = series
        # RMS of the stationary acceleration, from Parseval on the harmonics
        rms = np.sqrt(2.0 * np.sum(np.abs(omega**2 * coeff) ** 2))
        scale = excitation.rms_acceleration * excitation.weights[axis] / rms
        d, dd, ddd = (np.append(x, x[0]) * scale for x in (d, dd, ddd))
        pos[:, axis] = w * d
        vel[:, axis] = dw * d + w * dd
        acc[:, axis] = ddw * d + 2 * dw * dd + w * ddd
    return SeatMotion(time=t, position=pos, velocity=vel, acceleration=acc)
