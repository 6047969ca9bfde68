"""Tests of pilotdyn.noise: bias plus low-pass random noise (paper Section 4.4, SPEC section 6)."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pilotdyn.errors import PilotdynError
from pilotdyn.simulation.noise import (
    FILTER_ORDER,
    AppliedNoise,
    NoiseLevel,
    NoiseSpec,
    _quat_exp,
    _quat_log,
    _quat_mul,
    add_orientation_noise,
    add_vector_noise,
    apply_noise,
    channel_rng,
    resolve_noise_level,
)

FS = 200.0          # Hz
N = 4000            # 20 s


@pytest.fixture
def time():
    return np.arange(N) / FS


@pytest.fixture
def vector_signal(time):
    """(N, 3): a 3 Hz sine about 1.5, a constant, and a two-tone about −4 (any unit)."""
    return np.column_stack([
        1.5 + np.sin(2 * np.pi * 3.0 * time),
        np.full(N, 2.0),
        -4.0 + 5.0 * np.cos(2 * np.pi * 1.0 * time) + 0.3 * np.sin(2 * np.pi * 7.3 * time),
    ])


def _rotvec_motion(time):
    """(N, 3) rad, zero-mean world-axis rotation vectors of a few degrees."""
    return np.column_stack([
        0.10 * np.sin(2 * np.pi * 2.0 * time),
        0.05 * np.sin(2 * np.pi * 3.0 * time + 1.0),
        0.02 * np.cos(2 * np.pi * 5.0 * time),
    ])


@pytest.fixture
def orientation(time):
    """(N, 4) unit quaternions w, x, y, z, sensor to world, wobbling about a fixed attitude."""
    q0 = _quat_exp(np.array([0.3, 1.0, -2.0]))
    return _quat_mul(_quat_exp(_rotvec_motion(time)), q0[None, :])


def _random_part(noisy, exact, applied):
    return noisy - exact - np.asarray(applied.bias)


# --------------------------------------------------------------------------- levels


@pytest.mark.parametrize("level, eps", [("none", 0.0), ("low", 0.02), ("high", 0.10),
                                        ("LOW", 0.02), (NoiseLevel.HIGH, 0.10), (0.05, 0.05),
                                        (0, 0.0), (np.float64(0.3), 0.3)])
def test_resolve_noise_level(level, eps):
    assert resolve_noise_level(level) == eps


@pytest.mark.parametrize("level, word", [("medium", "medium"), (-0.1, "-0.1"),
                                         (float("nan"), "nan"), (float("inf"), "inf"),
                                         (None, "None"), (True, "True")])
def test_resolve_noise_level_rejects(level, word):
    with pytest.raises(PilotdynError, match="noise level") as info:
        resolve_noise_level(level)
    assert word in str(info.value)


def test_noise_spec_resolves_and_validates():
    spec = NoiseSpec("high", seed=3)
    assert spec.epsilon == 0.10 and spec.cutoff_hz == 5.0 and spec.seed == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.epsilon = 0.2
    with pytest.raises(PilotdynError, match="seed"):
        NoiseSpec(0.02, seed=-1)
    with pytest.raises(PilotdynError, match="seed"):
        NoiseSpec(0.02, seed=1.5)
    with pytest.raises(PilotdynError, match="cutoff_hz"):
        NoiseSpec(0.02, cutoff_hz=0.0, seed=1)
    with pytest.raises(TypeError):          # the seed is required: no unseeded noise
        NoiseSpec(0.02)


# --------------------------------------------------------------------------- vector noise


def test_zero_epsilon_returns_signal_unchanged(vector_signal, orientation):
    noisy, applied = add_vector_noise(vector_signal, 0.0, FS, 1)
    assert_array_equal(noisy, vector_signal)
    assert noisy is not vector_signal
    assert applied.bias == (0.0, 0.0, 0.0) and applied.random_rms == (0.0, 0.0, 0.0)
    q_noisy, _ = add_orientation_noise(orientation, "none", FS, 1)
    assert_allclose(q_noisy, orientation, rtol=0, atol=1e-15)


def test_sigma_is_rms_about_mean(vector_signal):
    _, applied = add_vector_noise(vector_signal, 0.1, FS, 2)
    expected = np.sqrt(np.mean((vector_signal - vector_signal.mean(axis=0)) ** 2, axis=0))
    assert_allclose(applied.sigma, expected, rtol=1e-14)
    assert_allclose(applied.sigma[0], 1 / np.sqrt(2), rtol=1e-12)   # sine of amplitude 1


@pytest.mark.parametrize("eps", [0.02, 0.10, 0.7])
def test_random_part_rms_is_exactly_eps_sigma(vector_signal, eps):
    noisy, applied = add_vector_noise(vector_signal, eps, FS, 11)
    random = _random_part(noisy, vector_signal, applied)
    target = eps * np.asarray(applied.sigma)
    assert_allclose(np.sqrt(np.mean(random ** 2, axis=0)), target, rtol=1e-12, atol=1e-15)
    assert_allclose(applied.random_rms, target, rtol=1e-12)
    assert_allclose(random.mean(axis=0), 0.0, atol=1e-14)            # the bias is the only offset


def test_constant_component_gets_no_noise(vector_signal):
    noisy, applied = add_vector_noise(vector_signal, 0.1, FS, 5)
    assert applied.sigma[1] == 0.0 and applied.bias[1] == 0.0
    assert_array_equal(noisy[:, 1], vector_signal[:, 1])


def test_one_dimensional_signal(time):
    angle = 0.2 * np.sin(2 * np.pi * 1.5 * time)              # rad, e.g. collective/angle
    noisy, applied = add_vector_noise(angle, "low", FS, 4)
    assert noisy.shape == angle.shape
    assert len(applied.sigma) == 1
    random = noisy - angle - applied.bias[0]
    assert_allclose(np.sqrt(np.mean(random ** 2)), 0.02 * applied.sigma[0], rtol=1e-12)


def _power_fraction_above(x, fs, f_limit):
    spectrum = np.abs(np.fft.rfft(x, axis=0)) ** 2
    freq = np.fft.rfftfreq(x.shape[0], 1 / fs)
    return spectrum[freq > f_limit].sum(axis=0) / spectrum.sum(axis=0)


def test_random_part_is_low_pass(vector_signal):
    noisy, applied = add_vector_noise(vector_signal, 0.1, FS, 21, cutoff_hz=5.0)
    random = _random_part(noisy, vector_signal, applied)[:, [0, 2]]
    above_10 = _power_fraction_above(random, FS, 10.0)
    assert np.all(above_10 < 0.01), above_10
    # and it is not trivially empty below: most of the power sits below the cut-off
    assert np.all(1 - _power_fraction_above(random, FS, 5.0) > 0.8)


def test_cutoff_is_honoured(vector_signal):
    noisy, applied = add_vector_noise(vector_signal, 0.1, FS, 21, cutoff_hz=20.0)
    random = _random_part(noisy, vector_signal, applied)[:, 0]
    assert _power_fraction_above(random, FS, 10.0) > 0.2      # 20 Hz lets 10–20 Hz through
    assert _power_fraction_above(random, FS, 40.0) < 0.01
    assert applied.cutoff_hz == 20.0 and applied.filter_order == FILTER_ORDER


def test_bias_statistics_over_seeds(vector_signal):
    eps, n_seeds = 0.1, 2000
    vector_signal = vector_signal[:400]          # 2 s are enough: the bias does not depend on N
    biases = np.array([add_vector_noise(vector_signal, eps, FS, s)[1].bias for s in range(n_seeds)])
    sigma = np.sqrt(np.mean((vector_signal - vector_signal.mean(axis=0)) ** 2, axis=0))
    for j in (0, 2):
        target = eps * sigma[j]
        # std of a sample std of n normals is about target / sqrt(2 n): allow 5 of those
        assert abs(biases[:, j].std() - target) < 5 * target / np.sqrt(2 * n_seeds)
        assert abs(biases[:, j].mean()) < 5 * target / np.sqrt(n_seeds)
    assert_array_equal(biases[:, 1], 0.0)


def test_same_seed_same_noise_other_seed_other_noise(vector_signal):
    a, ra = add_vector_noise(vector_signal, 0.1, FS, 123)
    b, rb = add_vector_noise(vector_signal, 0.1, FS, np.random.default_rng(123))
    c, _ = add_vector_noise(vector_signal, 0.1, FS, 124)
    assert_array_equal(a, b)
    assert ra.seed == 123 and rb.seed is None
    assert not np.allclose(a[:, 0], c[:, 0])


def test_input_not_modified(vector_signal):
    before = vector_signal.copy()
    add_vector_noise(vector_signal, 0.1, FS, 1)
    assert_array_equal(vector_signal, before)


# --------------------------------------------------------------------------- orientation noise


def test_orientation_stays_unit_and_sign_continuous(orientation):
    noisy, _ = add_orientation_noise(orientation, "high", FS, 8)
    assert_allclose(np.linalg.norm(noisy, axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.sum(noisy[1:] * noisy[:-1], axis=1) > 0.0)
    assert np.all(np.sum(noisy * orientation, axis=1) > 0.0)


def test_orientation_sign_continuity_is_restored(orientation):
    flipped = orientation.copy()
    flipped[N // 2:] *= -1.0                      # same rotations, a sign jump half way
    noisy, _ = add_orientation_noise(flipped, 0.1, FS, 8)
    assert np.all(np.sum(noisy[1:] * noisy[:-1], axis=1) > 0.0)


def test_orientation_sigma_is_world_axis_rms(orientation, time):
    _, applied = add_orientation_noise(orientation, 0.1, FS, 8)
    expected = np.sqrt(np.mean(_rotvec_motion(time) ** 2, axis=0))
    assert_allclose(applied.sigma, expected, rtol=1e-3)


def test_orientation_error_matches_eps(orientation):
    eps = 0.1
    noisy, applied = add_orientation_noise(orientation, eps, FS, 9)
    # the error rotation, in world axes: q_err = q_noisy ⊗ q*
    conj = orientation * np.array([1.0, -1.0, -1.0, -1.0])
    err = _quat_log(_quat_mul(noisy, conj))                       # (N, 3) rad
    assert_allclose(err.mean(axis=0), applied.bias, rtol=1e-9, atol=1e-15)
    random = err - np.asarray(applied.bias)
    target = eps * np.asarray(applied.sigma)
    assert_allclose(np.sqrt(np.mean(random ** 2, axis=0)), target, rtol=1e-9)
    angle_rms = np.sqrt(np.mean(np.sum(err ** 2, axis=1)))
    assert_allclose(angle_rms ** 2, np.sum(np.square(applied.bias) + target ** 2), rtol=1e-9)
    assert _power_fraction_above(random, FS, 10.0).max() < 0.01


def test_orientation_noise_is_about_world_axes(orientation):
    """Left multiplication: motion about world Z only gives an error about world Z only."""
    q0 = _quat_exp(np.array([0.3, 1.0, -2.0]))
    # motion only about world Z → σ_x = σ_y = 0 → the error is about world Z only
    t = np.arange(N) / FS
    rv = np.column_stack([np.zeros(N), np.zeros(N), 0.05 * np.sin(2 * np.pi * 2 * t)])
    q = _quat_mul(_quat_exp(rv), q0[None, :])
    noisy, applied = add_orientation_noise(q, 0.1, FS, 3)
    assert applied.sigma[0] < 1e-12 and applied.sigma[1] < 1e-12
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    err = _quat_log(_quat_mul(noisy, conj))
    assert_allclose(err[:, :2], 0.0, atol=1e-12)


def test_orientation_same_seed(orientation):
    a, _ = add_orientation_noise(orientation, 0.1, FS, 5)
    b, _ = add_orientation_noise(orientation, 0.1, FS, 5)
    c, _ = add_orientation_noise(orientation, 0.1, FS, 6)
    assert_array_equal(a, b)
    assert not np.allclose(a, c)


# --------------------------------------------------------------------------- channels


@pytest.fixture
def channels(vector_signal, orientation, time):
    return {
        "imu/forearm/position": vector_signal,
        "imu/forearm/orientation": orientation,
        "collective/angle": 0.2 * np.sin(2 * np.pi * 1.5 * time),
    }


def test_apply_noise_records(channels):
    spec = NoiseSpec("low", seed=42)
    noisy, applied = apply_noise(channels, spec, FS)
    assert list(noisy) == list(channels) == list(applied)
    for name, record in applied.items():
        assert isinstance(record, AppliedNoise)
        assert record.channel == name and record.seed == 42 and record.epsilon == 0.02
        assert noisy[name].shape == np.shape(channels[name])
    assert applied["imu/forearm/orientation"].kind == "orientation"
    assert applied["imu/forearm/position"].kind == "vector"
    assert_allclose(np.linalg.norm(noisy["imu/forearm/orientation"], axis=1), 1.0, atol=1e-12)
    d = applied["collective/angle"].as_dict()
    assert d["channel"] == "collective/angle" and isinstance(d["bias"], list)


def test_apply_noise_channels_are_independent(channels, time):
    spec = NoiseSpec(0.1, seed=7)
    noisy, _ = apply_noise(channels, spec, FS)
    more = dict(channels)
    more["imu/upper_arm/position"] = channels["imu/forearm/position"] * 0.5
    reordered = dict(reversed(list(more.items())))
    noisy_more, _ = apply_noise(reordered, spec, FS)
    for name in channels:
        assert_array_equal(noisy_more[name], noisy[name])
    alone, _ = apply_noise({"collective/angle": channels["collective/angle"]}, spec, FS)
    assert_array_equal(alone["collective/angle"], noisy["collective/angle"])
    # two channels with the same data but different names get different noise
    same = channels["imu/forearm/position"]
    pair, _ = apply_noise({"a/position": same, "b/position": same}, spec, FS)
    assert not np.allclose(pair["a/position"], pair["b/position"])


def test_apply_noise_matches_channel_rng(channels):
    spec = NoiseSpec(0.1, seed=7)
    noisy, _ = apply_noise(channels, spec, FS)
    direct, _ = add_vector_noise(channels["collective/angle"], 0.1, FS,
                                 channel_rng(7, "collective/angle"))
    assert_array_equal(noisy["collective/angle"], direct)
    other, _ = apply_noise(channels, NoiseSpec(0.1, seed=8), FS)
    assert not np.allclose(other["collective/angle"], noisy["collective/angle"])


def test_apply_noise_explicit_orientation_channels(channels):
    renamed = {"att": channels["imu/forearm/orientation"]}
    _, applied = apply_noise(renamed, NoiseSpec(0.1, seed=1), FS, orientation_channels=["att"])
    assert applied["att"].kind == "orientation"
    with pytest.raises(PilotdynError, match="'nope'"):
        apply_noise(renamed, NoiseSpec(0.1, seed=1), FS, orientation_channels=["nope"])


def test_apply_noise_errors_name_the_channel(channels):
    bad = dict(channels)
    bad["imu/forearm/position"] = channels["imu/forearm/position"].copy()
    bad["imu/forearm/position"][10, 1] = np.nan
    with pytest.raises(PilotdynError, match="'imu/forearm/position'.*non-finite"):
        apply_noise(bad, NoiseSpec(0.1, seed=1), FS)
    with pytest.raises(PilotdynError, match="'time'"):
        apply_noise({"time": np.arange(10.0)}, NoiseSpec(0.1, seed=1), FS)
    with pytest.raises(PilotdynError, match="spec"):
        apply_noise(channels, 0.1, FS)
    wrong = {"imu/forearm/orientation": channels["imu/forearm/orientation"][:, :3]}
    with pytest.raises(PilotdynError, match=r"'imu/forearm/orientation'.*\(n_samples, 4\)"):
        apply_noise(wrong, NoiseSpec(0.1, seed=1), FS)


# --------------------------------------------------------------------------- bad inputs


def test_bad_inputs_raise(vector_signal, orientation):
    with pytest.raises(PilotdynError, match="epsilon"):
        add_vector_noise(vector_signal, -0.01, FS, 1)
    with pytest.raises(PilotdynError, match="'loud'"):
        add_vector_noise(vector_signal, "loud", FS, 1)
    nan_signal = vector_signal.copy()
    nan_signal[3, 0] = np.nan
    with pytest.raises(PilotdynError, match=r"signal contains a non-finite value .* \(3, 0\)"):
        add_vector_noise(nan_signal, 0.1, FS, 1)
    with pytest.raises(PilotdynError, match="rng"):
        add_vector_noise(vector_signal, 0.1, FS, None)
    with pytest.raises(PilotdynError, match="sample_rate_hz"):
        add_vector_noise(vector_signal, 0.1, 0.0, 1)
    with pytest.raises(PilotdynError, match="cutoff_hz.*Nyquist"):
        add_vector_noise(vector_signal, 0.1, FS, 1, cutoff_hz=150.0)
    with pytest.raises(PilotdynError, match="signal must have shape"):
        add_vector_noise(np.zeros((5, 2, 2)), 0.1, FS, 1)
    with pytest.raises(PilotdynError, match="at least 2 samples"):
        add_vector_noise(np.zeros((1, 3)), 0.1, FS, 1)
    with pytest.raises(PilotdynError, match="real numeric"):
        add_vector_noise(np.zeros(5, dtype=complex), 0.1, FS, 1)


@pytest.mark.parametrize("shape", [(100, 3), (100,), (100, 4, 1), (100, 5)])
def test_orientation_wrong_shape(shape):
    q = np.zeros(shape)
    with pytest.raises(PilotdynError, match=r"quaternions must have shape \(n_samples, 4\)"):
        add_orientation_noise(q, 0.1, FS, 1)


def test_orientation_not_unit(orientation):
    q = orientation.copy()
    q[17] *= 1.01
    with pytest.raises(PilotdynError, match="unit quaternions; sample 17"):
        add_orientation_noise(q, 0.1, FS, 1)


def test_orientation_deviation_against_scipy_rotations():
    """δ_i = Log(q_i ⊗ q̄*) against scipy's rotations (mean, composition, rotation vector), with
    quaternions of both signs (the mean and the deviation ignore the sign)."""
    from scipy.spatial.transform import Rotation

    from pilotdyn.simulation.noise import orientation_deviation

    rng = np.random.default_rng(7)
    base = Rotation.from_rotvec([0.3, -1.1, 0.4])
    rot = Rotation.from_rotvec(0.2 * rng.standard_normal((400, 3))) * base
    xyzw = rot.as_quat()
    wxyz = xyzw[:, [3, 0, 1, 2]] * rng.choice([-1.0, 1.0], size=(400, 1))
    ref = (rot * rot.mean().inv()).as_rotvec()
    assert np.allclose(orientation_deviation(wxyz), ref, rtol=0, atol=1e-12)
