"""Issue 17: each imperfection model of simulation.sensor_errors has the statistics it claims."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from pilotdyn.errors import ConfigurationError
from pilotdyn.model.sensors import ImuMount
from pilotdyn.simulation.sensor_errors import (
    DEG,
    PERFECT,
    REALISTIC,
    bias_drift_sd,
    dropped_packets,
    fusion_orientation,
    imperfections_from_mapping,
    inertial_errors,
    perturbed_mount,
    quantise,
    white_sigma,
)


def test_white_noise_has_the_density_it_claims():
    rng = np.random.default_rng(1)
    n, rate, density = 200_000, 100.0, 0.1 * DEG
    err, bias = inertial_errors(n, rate, density, 0.0, 0.0, 60.0, rng)
    assert not bias.any()
    assert_allclose(err.std(axis=0), white_sigma(density, rate), rtol=0.01)
    # one-sided PSD (Welch) flat at density^2
    from scipy.signal import welch
    f, p = welch(err[:, 0], fs=rate, nperseg=1024)
    assert_allclose(np.median(p[5:-5]), density**2, rtol=0.05)


def test_bias_is_constant_per_record_with_the_claimed_spread():
    draws = np.array([inertial_errors(10, 100.0, 0.0, 0.02, 0.0, 60.0, np.random.default_rng(s))[1][:, 0]
                      for s in range(2000)])
    assert np.all(draws == draws[:, :1])          # constant along each record
    assert draws[:, 0].std() == pytest.approx(0.02, rel=0.05)


def test_bias_instability_is_a_gauss_markov_process():
    rate, tau, sigma = 100.0, 2.0, 0.01
    _, bias = inertial_errors(200_000, rate, 0.0, 0.0, sigma, tau, np.random.default_rng(2))
    x = bias[:, 0]
    assert x.std() == pytest.approx(sigma, rel=0.1)
    lag = int(tau * rate)
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.07)   # correlation e^-1 at one time constant


def test_bias_drift_between_rest_and_excitation_is_what_bias_drift_sd_says():
    """The mean of the simulated drift over 3-5 s minus its mean over 5-35 s, over 600 draws of
    3 axes: its SD is the closed form's within 6 % (the SD of 1800 draws is itself within 3.3 %
    at 2 sigma)."""
    rng = np.random.default_rng(4)
    d = []
    for _ in range(600):
        _, b = inertial_errors(3500, 100.0, 0.0, 0.0, 1.0, 60.0, rng)
        d.append(b[300:500].mean(axis=0) - b[500:].mean(axis=0))
    assert np.std(d) == pytest.approx(bias_drift_sd(1.0, 60.0, (3.0, 5.0), (5.0, 35.0)), rel=0.06)
    # limits: a drift much slower than the record does not move; a fast one averages out as 1/sqrt(T)
    assert bias_drift_sd(1.0, 1e6, (0.0, 2.0), (2.0, 32.0)) < 0.01
    assert bias_drift_sd(1.0, 0.01, (0.0, 2.0), (2.0, 32.0)) == pytest.approx(
        math.sqrt(2 * 0.01 / 2.0 + 2 * 0.01 / 30.0), rel=0.02)
    assert bias_drift_sd(0.0, 60.0, (0.0, 2.0), (2.0, 32.0)) == 0.0
    with pytest.raises(ValueError, match="not disjoint"):
        bias_drift_sd(1.0, 60.0, (0.0, 3.0), (2.0, 32.0))


def _tilted(angle_deg):
    return Rotation.from_rotvec([angle_deg * DEG, 0.3, 0.7]).as_matrix()


def test_fusion_at_rest_removes_the_bias_and_keeps_the_tilt():
    rate, n = 100.0, 3000
    R = _tilted(10.0)
    rng = np.random.default_rng(3)
    bias = np.array([0.01, -0.02, 0.015])
    gyro = bias + rng.normal(0, white_sigma(0.1 * DEG, rate), (n, 3))
    acc = R.T @ [0, 0, 9.80665] + rng.normal(0, white_sigma(0.002, rate), (n, 3))
    q = fusion_orientation(gyro, acc, rate, R, 1.0, slice(0, 400))
    err = Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_matrix(R).inv()
    tilt = np.degrees(np.arccos(np.clip(err.apply([0, 0, 1])[:, 2], -1, 1)))
    # tilt held by the accelerometer: its noise (0.08 deg per sample) filtered below 1 Hz
    assert np.sqrt(np.mean(tilt**2)) < 0.05 and tilt.max() < 0.2
    # heading integrates the residual bias (noise / sqrt(400 samples) of the rest): small
    assert np.degrees(err.magnitude()).max() < 1.0


def test_fusion_heading_drifts_with_an_uncorrected_bias():
    rate, n = 100.0, 2000
    R = np.eye(3)
    gyro = np.tile([0.0, 0.0, 0.01], (n, 1))          # 0.01 rad/s about the vertical, no rest
    acc = np.tile([0.0, 0.0, 9.80665], (n, 1))
    q = fusion_orientation(gyro, acc, rate, R, 1.0, None)
    yaw = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]
    assert yaw[-1] == pytest.approx(0.01 * (n - 1) / rate, rel=1e-3)


def test_fusion_tilt_follows_a_linear_acceleration_below_the_crossover():
    # a sensor at rest under a horizontal acceleration of 0.5 m/s^2: the filter tilts towards
    # the apparent vertical (atan(a/g)) through a first-order low-pass at the cross-over,
    # 1 / sqrt(1 + (f / 1 Hz)^2): fully at 0.05 Hz, 1/20 of it at 20 Hz
    rate, n = 100.0, 6000
    t = np.arange(n) / rate
    full = math.degrees(math.atan(0.5 / 9.80665))
    for f in (0.05, 1.0, 20.0):
        expected = full / math.sqrt(1.0 + f**2)
        a = 0.5 * np.sin(2 * np.pi * f * t)
        acc = np.column_stack([-a, np.zeros(n), np.full(n, 9.80665)])   # f = a - g in sensor axes
        q = fusion_orientation(np.zeros((n, 3)), acc, rate, np.eye(3), 1.0, None)
        pitch = np.degrees(Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 1])
        amp = np.max(np.abs(pitch[n // 2:]))
        assert amp == pytest.approx(expected, rel=0.12)


def test_perturbed_mount_angles_and_offsets_stay_in_their_bounds():
    m = ImuMount("upper_arm", "upper_arm", (0.14, 0.0, 0.045), (0.0, 0.0, 0.0))
    draws = [perturbed_mount(m, 20.0, 0.03, np.random.default_rng(s)) for s in range(500)]
    ang = np.array([np.degrees(Rotation.from_rotvec(d.rotation).magnitude()) for d in draws])
    off = np.array([np.linalg.norm(d.offset - m.offset) for d in draws])
    assert ang.max() <= 20.0 + 1e-9 and off.max() <= 0.03 + 1e-12
    assert ang.mean() == pytest.approx(10.0, abs=1.0) and off.mean() == pytest.approx(0.015, abs=0.0015)


def test_dropped_packets_are_isolated_and_counted():
    keep = dropped_packets(1000, 5, np.random.default_rng(4))
    lost = np.flatnonzero(~keep)
    assert lost.size == 5 and np.all(np.diff(lost) > 1) and lost.min() >= 10 and lost.max() < 990


def test_quantiser_error_is_uniform_within_half_a_step():
    x = np.random.default_rng(5).uniform(-20, 20, 100_000)
    y = quantise(x, 12, -30.0, 30.0)
    step = 60.0 / 4095
    assert np.abs(y - x).max() <= step / 2 + 1e-12
    assert np.std(y - x) == pytest.approx(step / math.sqrt(12), rel=0.02)
    assert len(np.unique(np.round((y + 30.0) / step))) <= 4096


def test_imperfections_from_mapping_checks_fields():
    imp = imperfections_from_mapping({"gyro_noise_density_dps": 0.05, "dropped_packets": 2, "acc_bias": 1})
    assert imp.gyro_noise_density_dps == 0.05 and imp.dropped_packets == 2
    assert imp.acc_bias == 1.0 and type(imp.acc_bias) is float  # an integer is a number
    assert imp.acc_noise_density == REALISTIC.acc_noise_density
    assert imperfections_from_mapping({}, PERFECT) == PERFECT


@pytest.mark.parametrize("values, message", [
    ({"gyro_noise": 1.0}, "unknown field 'gyro_noise' (known: gyro_noise_density_dps, "),
    ({"acc_bias": -1.0}, "field acc_bias must be at least 0, got -1.0"),
    ({"acc_bias": float("nan")}, "field acc_bias must be a finite number, got nan"),
    ({"acc_bias": "0.1"}, "field acc_bias must be a finite number, got '0.1'"),
    ({"dropped_packets": 2.0}, "field dropped_packets must be an integer, got 2.0"),
    ({"collective_bits": -1}, "field collective_bits must be at least 0, got -1"),
    ({"exact_orientation": 1}, "field exact_orientation must be true or false, got 1"),
    ({"daq_rate_hz": 0.0}, "field daq_rate_hz must be positive, got 0.0"),
    ({"bias_time_constant": 0}, "field bias_time_constant must be positive, got 0"),
])
def test_imperfections_from_mapping_names_the_source_and_the_field(values, message):
    with pytest.raises(ConfigurationError) as err:
        imperfections_from_mapping(values, source="imperfections file 'rig.toml'")
    assert str(err.value).startswith(f"imperfections file 'rig.toml': {message}")
