"""The information limit of one record on the impedance (validation/information.py), against
the scatter of an efficient estimator over noise draws."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from pilotdyn.errors import PilotdynError
from pilotdyn.validation.information import impedance_bound

RATE, N = 100.0, 3000
M = np.array([[0.040, 0.004], [0.004, 0.010]])          # kg m^2
K = np.array([[40.0, 2.0], [2.0, 10.0]])                # N m/rad
R = np.array([[0.40, 0.03], [0.03, 0.10]])              # N m s/rad
B = np.array([[0.10, 0.0, 0.05], [0.02, 0.0, 0.01]])    # N m per m/s^2
SIG_C, SIG_G = 2e-5, 2e-3                               # rad, rad/s per sample (white)
BAND = (0.3, 15.0)


def _seat(rng):
    """Band-limited random seat acceleration, (N, 3) m/s^2."""
    spec = np.fft.rfft(rng.standard_normal((N, 3)), axis=0)
    f = np.fft.rfftfreq(N, 1 / RATE)
    spec[(f < 0.5) | (f > 12.0)] = 0.0
    a = np.fft.irfft(spec, n=N, axis=0)
    return a / a.std()


def _channels(theta, A, w):
    """(z_c, i w z_g) of the linear reduced model on the bins ``w`` for the input's DFT ``A``."""
    Kt = np.array([[theta[0], theta[1]], [theta[1], theta[2]]])
    Rt = np.array([[theta[3], theta[4]], [theta[4], theta[5]]])
    Z = Kt[None] - w[:, None, None] ** 2 * M[None] + 1j * w[:, None, None] * Rt[None]
    z = np.linalg.solve(Z, (A @ B.T)[:, :, None])[:, :, 0]
    return z[:, 0], 1j * w * z[:, 1]


def test_bound_is_the_scatter_of_an_efficient_estimator():
    """Output-error maximum likelihood (white, known noise; finite-difference Jacobian, so
    independent of the bound's derivatives) over 150 noise draws: its SD per entry matches the
    bound evaluated on one draw's measured error spectra within 30 % (15 % on the mean of the
    six ratios; an SD over 150 draws is itself uncertain by 6 %, the Welch spectra by about 5 %),
    with no bias. A bound off by a factor of √2 (a lost factor 2 in the spectra) fails it."""
    rng = np.random.default_rng(3)
    a = _seat(rng)
    t = np.arange(N) / RATE
    f = np.fft.rfftfreq(N, 1 / RATE)
    full = np.fft.rfft(a, axis=0)
    zc_f, zg_f = _channels(np.r_[K[0, 0], K[0, 1], K[1, 1], R[0, 0], R[0, 1], R[1, 1]], full[1:], 2 * np.pi * f[1:])
    zc = np.fft.irfft(np.r_[0, zc_f], n=N)                 # the true collective angle, rad
    vg = np.fft.irfft(np.r_[0, zg_f], n=N)                 # the true grip rate, rad/s
    k = (f >= BAND[0]) & (f <= BAND[1])
    w, A = 2 * np.pi * f[k], full[k]
    theta0 = np.r_[K[0, 0], K[0, 1], K[1, 1], R[0, 0], R[0, 1], R[1, 1]]
    est = []
    for _ in range(150):
        yc = np.fft.rfft(zc + SIG_C * rng.standard_normal(N))[k]
        yg = np.fft.rfft(vg + SIG_G * rng.standard_normal(N))[k]

        def resid(th):
            c, g = _channels(th * theta0, A, w)
            r = np.r_[(yc - c) / SIG_C, (yg - g) / SIG_G]
            return np.r_[r.real, r.imag]
        est.append(least_squares(resid, np.ones(6), x_scale=1.0).x * theta0)
    est = np.array(est)
    bound = impedance_bound(M, K, R, B, t, a, SIG_C * rng.standard_normal(N), SIG_G * rng.standard_normal(N),
                            low_hz=BAND[0], high_hz=BAND[1])
    sd = est.std(axis=0, ddof=1)
    np.testing.assert_allclose(sd / bound.stderr, 1.0, atol=0.3)
    assert abs(np.mean(sd / bound.stderr) - 1.0) < 0.15
    assert np.all(np.abs(est.mean(axis=0) - theta0) < 4 * sd / np.sqrt(len(est)))
    # the off-diagonal damping is the least determined relative entry, as on the arm
    assert bound.percent[4] == bound.percent.max()


def test_bound_scales_with_the_noise_and_the_cross_spectrum_of_independent_errors_is_negligible():
    rng = np.random.default_rng(5)
    a = _seat(rng)
    t = np.arange(N) / RATE
    ec, eg = SIG_C * rng.standard_normal(N), SIG_G * rng.standard_normal(N)
    one = impedance_bound(M, K, R, B, t, a, ec, eg)
    two = impedance_bound(M, K, R, B, t, a, 2 * ec, 2 * eg)
    np.testing.assert_allclose(two.stderr, 2 * one.stderr, rtol=1e-9)
    indep = impedance_bound(M, K, R, B, t, a, ec, eg, cross=False)
    np.testing.assert_allclose(indep.stderr, one.stderr, rtol=0.1)
    assert one.records_for(5.0).min() >= 1
    np.testing.assert_array_equal(one.records_for(5.0), np.maximum(1, np.ceil((one.percent / 5.0) ** 2)))


def test_bound_refuses_mismatched_or_short_records():
    t = np.arange(N) / RATE
    a = np.zeros((N, 3))
    with pytest.raises(PilotdynError, match="do not match"):
        impedance_bound(M, K, R, B, t, a[:-1], np.zeros(N), np.zeros(N))
    with pytest.raises(PilotdynError, match="Welch segments"):
        impedance_bound(M, K, R, B, t[:400], a[:400], np.zeros(400), np.zeros(400))
    with pytest.raises(PilotdynError, match="no frequency"):
        impedance_bound(M, K, R, B, t, a, *np.random.default_rng(0).standard_normal((2, N)), low_hz=60.0, high_hz=70.0)
    with pytest.raises(PilotdynError, match="no information"):
        impedance_bound(M, K, R, B, t, a, *np.random.default_rng(0).standard_normal((2, N)))


def test_a_clock_error_is_systematic_not_noise():
    """A 2 ms shift of the collective channel (an error coherent with the seat input: a bias of
    the record, not scatter) is taken out of the spectra by default: the bound is then the
    white noise's alone within 10 %; kept, it is larger."""
    rng = np.random.default_rng(8)
    a = _seat(rng)
    t = np.arange(N) / RATE
    f = np.fft.rfftfreq(N, 1 / RATE)
    zc_f, _ = _channels(np.r_[K[0, 0], K[0, 1], K[1, 1], R[0, 0], R[0, 1], R[1, 1]],
                        np.fft.rfft(a, axis=0)[1:], 2 * np.pi * f[1:])
    rate_c = np.fft.irfft(np.r_[0, 1j * 2 * np.pi * f[1:] * zc_f], n=N)   # true collective rate
    ec, eg = SIG_C * rng.standard_normal(N), SIG_G * rng.standard_normal(N)
    shifted = ec + 2e-3 * rate_c
    assert np.std(2e-3 * rate_c) > 3 * SIG_C
    noise = impedance_bound(M, K, R, B, t, a, ec, eg)
    removed = impedance_bound(M, K, R, B, t, a, shifted, eg)
    kept = impedance_bound(M, K, R, B, t, a, shifted, eg, systematic="keep")
    np.testing.assert_allclose(removed.stderr, noise.stderr, rtol=0.1)
    assert np.all(kept.stderr[[0, 1, 3, 4]] > 1.5 * noise.stderr[[0, 1, 3, 4]])
    with pytest.raises(PilotdynError, match="systematic"):
        impedance_bound(M, K, R, B, t, a, ec, eg, systematic="drop")


def test_a_free_coupling_knows_less_than_a_symmetric_one():
    """Without the symmetry (each equation its own coupling) the off-diagonal is less
    determined; the diagonal about as well; 8 named entries."""
    rng = np.random.default_rng(6)
    a = _seat(rng)
    t = np.arange(N) / RATE
    ec, eg = SIG_C * rng.standard_normal(N), SIG_G * rng.standard_normal(N)
    sym = impedance_bound(M, K, R, B, t, a, ec, eg)
    free = impedance_bound(M, K, R, B, t, a, ec, eg, coupling="free")
    assert free.entries == ("K[00]", "K[01]", "K[10]", "K[11]", "R[00]", "R[01]", "R[10]", "R[11]")
    assert free.covariance.shape == (8, 8)
    for name in ("K[01]", "R[01]"):
        assert free.stderr[free.entries.index(name)] > 1.05 * sym.stderr[sym.entries.index(name)]
    for name in ("K[00]", "K[11]", "R[00]", "R[11]"):
        assert free.stderr[free.entries.index(name)] >= 0.999 * sym.stderr[sym.entries.index(name)]
    with pytest.raises(PilotdynError, match="coupling"):
        impedance_bound(M, K, R, B, t, a, ec, eg, coupling="both")


def test_a_third_channel_adds_information_and_a_useless_one_none():
    """The collective's rate measured on its own: a precise one makes the collective entries
    better known, one a thousand times noisier than the angle's derivative changes nothing."""
    rng = np.random.default_rng(9)
    a = _seat(rng)
    t = np.arange(N) / RATE
    ec, eg = SIG_C * rng.standard_normal(N), SIG_G * rng.standard_normal(N)
    two = impedance_bound(M, K, R, B, t, a, ec, eg)
    dens_angle = SIG_C * np.sqrt(2 / RATE)                  # one-sided density of the angle noise
    good = impedance_bound(M, K, R, B, t, a, ec, eg, collective_rate_density=dens_angle * 2 * np.pi * 0.5)
    useless = impedance_bound(M, K, R, B, t, a, ec, eg, collective_rate_density=1e3 * dens_angle * 2 * np.pi * 50)
    assert good.stderr[0] < 0.9 * two.stderr[0] and good.stderr[3] < 0.9 * two.stderr[3]
    np.testing.assert_allclose(useless.stderr, two.stderr, rtol=1e-4)
