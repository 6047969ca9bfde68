"""Clock offset from the kinematic consistency of the gyroscopes and the collective
(estimation/calibration.py), on synthetic channels whose lag is known."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

from pilotdyn.estimation.calibration import estimate_clock_offset

RATE = 100.0


def _record(seed, lag, noise=0.02, duration=34.0, rest=4.0):
    # two independent rates of different spectra, six channels mixing them, white gyroscope
    # noise; the collective turns at n . u and its clock lags by ``lag``
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration * RATE)) / RATE
    sos1 = butter(4, [0.5, 8.0], btype="bandpass", fs=RATE, output="sos")
    sos2 = butter(2, [0.3, 2.0], btype="bandpass", fs=RATE, output="sos")
    u = np.column_stack([sosfiltfilt(sos1, rng.standard_normal(t.size)),
                         3.0 * sosfiltfilt(sos2, rng.standard_normal(t.size))])
    u[t < rest] = 0.0
    G = np.random.default_rng(99).standard_normal((6, 2))
    gyros = u @ G.T + noise * rng.standard_normal((t.size, 6))
    n7 = np.array([1.0, 0.6])
    rate_c = CubicSpline(t, u @ n7)
    angle = rate_c.antiderivative()
    collective = angle(t - lag)           # c(t) = angle(t - lag): c'(t + lag) = n . u(t)
    return t, gyros, collective, (t > rest + 1.5), (t > 0.5) & (t < rest - 0.2)


def test_bias_compensated_lag_is_unbiased_and_its_interval_covers():
    lag = 0.0123
    e_bc, covered = [], []
    for seed in range(6):
        t, W, c, mask, rest = _record(seed, lag, noise=0.05)
        d_bc, se, _ = estimate_clock_offset(t, W, c, RATE, 0.05, mask, noise_mask=rest)
        e_bc.append(d_bc - lag)
        covered.append(abs(d_bc - lag) <= 1.96 * se)
        assert 1e-6 < se < 1e-3
    e_bc = np.array(e_bc)
    # mean within 3 standard errors of the mean, and 5 of 6 intervals covering at least
    assert abs(e_bc.mean()) < 3 * e_bc.std(ddof=1) / np.sqrt(e_bc.size) + 1e-5
    assert sum(covered) >= 5


def test_exact_channels_give_the_lag():
    t, W, c, mask, rest = _record(0, -0.0071, noise=1e-6)
    d, se, rel = estimate_clock_offset(t, W, c, RATE, 0.05, mask, noise_mask=rest)
    # (a 37 us deterministic error of the spline and band-pass on this record: 0.1 ms tolerance)
    assert d == pytest.approx(-0.0071, abs=1e-4) and rel < 1e-2
