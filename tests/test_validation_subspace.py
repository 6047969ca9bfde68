"""Tests of pilotdyn.subspace: N4SID models, poles, H1 frequency response, fit.

Reference problem: a 2-DOF mass-spring-damper on a moving base with modal damping,
built from chosen modes (3.7 Hz, ζ = 0.12 and 7.2 Hz, ζ = 0.22, the paper's Table 7
frequencies), input base acceleration (m/s²), output the relative displacement of
the second mass (m); 30 s at 200 Hz of band-limited (0.2–15 Hz) random input.
The samples are produced by the exact first-order-hold discretisation (the response
to the piecewise-linear input through the samples, as ``scipy.signal.lsim``), or the
zero-order-hold one where a test inverts it.
"""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal
from scipy.linalg import block_diag

from pilotdyn.errors import PilotdynError
from pilotdyn.model.linearization import LinearModel, Mode, match_modes
from pilotdyn.validation.subspace import (
    StateSpaceModel,
    decimate_record,
    decimation_factor,
    fit_percent,
    frequency_response_h1,
    identify_modes,
    identify_state_space,
    modal_parameters,
    state_space_to_dict,
    to_control,
)

FS = 200.0            # Hz
DURATION = 30.0       # s
MODES_BRIEF = ((3.7, 0.12), (7.2, 0.22))
MODES_TABLE7 = ((3.71, 0.53), (7.16, 0.34))     # paper Table 7, imposed
MODES_TABLE10 = ((6.61, 0.33), (11.62, 0.41))   # paper Table 10, imposed


# ------------------------------------------------------------------------ helpers

def two_dof_base_excited(modes, masses=(1.0, 0.5), mode_angle=3 * np.pi / 4):
    """Continuous (A, B, C, D) of a 2-DOF chain with the given modes.

    Mode shapes Φ = M^-½ R(mode_angle) (so Φᵀ M Φ = I), K = Φ⁻ᵀ Ω² Φ⁻¹,
    C_damp = Φ⁻ᵀ 2ZΩ Φ⁻¹: the poles are exactly -ζω ± jω√(1-ζ²). State
    [x1, x2, ẋ1, ẋ2] (relative to the base, m, m/s); input base acceleration, m/s²;
    output x2, m. The angle 3π/4 makes both modes clearly visible in x2.
    """
    m = np.asarray(masses, dtype=float)
    c, s = np.cos(mode_angle), np.sin(mode_angle)
    phi = np.diag(1 / np.sqrt(m)) @ np.array([[c, -s], [s, c]])
    phi_inv = np.linalg.inv(phi)
    w = 2 * np.pi * np.array([f for f, _ in modes])
    z = np.array([zeta for _, zeta in modes])
    K = phi_inv.T @ np.diag(w ** 2) @ phi_inv
    Cd = phi_inv.T @ np.diag(2 * z * w) @ phi_inv
    Minv = np.diag(1 / m)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ Cd]])
    B = np.array([[0.0], [0.0], [-1.0], [-1.0]])
    C = np.array([[0.0, 1.0, 0.0, 0.0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def band_limited_noise(n, rng, band=(0.2, 15.0), fs=FS):
    sos = signal.butter(4, band, btype="bandpass", fs=fs, output="sos")
    return signal.sosfiltfilt(sos, rng.standard_normal(n))


def simulate(system, u, method="foh", fs=FS):
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete(system, 1 / fs, method=method)
    _, y, _ = signal.dlsim((Ad, Bd, Cd, Dd, 1 / fs), u)
    return y[:, 0], StateSpaceModel(Ad, Bd, Cd, Dd, 1 / fs)


def continuous_frf(system, f_hz):
    A, B, C, D = system
    return np.array([(C @ np.linalg.solve(2j * np.pi * f * np.eye(A.shape[0]) - A, B) + D)[0, 0]
                     for f in f_hz])


def as_arrays(poles):
    return (np.array([p.frequency_hz for p in poles]),
            np.array([p.damping_ratio for p in poles]))


def assert_poles_close(poles, modes, rtol_frequency, atol_damping):
    """Every true mode ``(f, ζ)`` has its pole (paired by match_modes, not by position)."""
    assert len(poles) == len(modes), poles
    match = match_modes([Mode(*m) for m in modes], poles)
    assert not match.unmatched_reference, poles
    f, z = as_arrays([e for _, e in match.pairs])
    assert_allclose(f, [m[0] for m in modes], rtol=rtol_frequency)
    assert_allclose(z, [m[1] for m in modes], atol=atol_damping)


@pytest.fixture(scope="module")
def experiment():
    """Noise-free record of the reference problem: (system, u, y, true discrete model)."""
    rng = np.random.default_rng(20240611)
    system = two_dof_base_excited(MODES_BRIEF)
    u = band_limited_noise(int(DURATION * FS), rng)
    y, truth = simulate(system, u)
    return system, u, y, truth


# ------------------------------------------------------------------------ modal parameters

def test_modal_parameters_of_the_reference_system():
    poles = modal_parameters(two_dof_base_excited(MODES_BRIEF)[0])
    assert all(isinstance(p, Mode) for p in poles)
    assert_poles_close(poles, MODES_BRIEF, rtol_frequency=1e-12, atol_damping=1e-12)


def test_modal_parameters_real_and_marginal_poles():
    # stable real, unstable real, origin; one pair at 2 Hz, zeta 0.1
    w = 2 * np.pi * 2.0
    pair = np.array([[0.0, 1.0], [-w ** 2, -2 * 0.1 * w]])
    A = block_diag(np.array([[-2 * np.pi * 1.0]]), np.array([[2 * np.pi * 5.0]]),
                         np.zeros((1, 1)), pair)
    poles = modal_parameters(A)
    f, z = as_arrays(poles)
    assert_allclose(f, [0.0, 1.0, 2.0, 5.0], atol=1e-12)
    assert_allclose(z, [0.0, 1.0, 0.1, -1.0], atol=1e-12)


def test_linearised_and_state_space_modes_in_one_order():
    """Two pairs of one natural frequency, 5/(2 pi) Hz: -4 +- 3j (zeta 0.8) listed by LAPACK before
    -3 +- 4j (zeta 0.6). The linearised mechanism's modes and a state-space model's poles, whose
    k-th entries validate compares, are both in frequency then damping order."""
    A = block_diag(np.array([[-4.0, 3.0], [-3.0, -4.0]]), np.array([[-3.0, 4.0], [-4.0, -3.0]]))
    lin = LinearModel(A, np.zeros((4, 3)), (0, 1), np.zeros((8, 2)))
    for modes in (lin.modes(), modal_parameters(A)):
        f, z = as_arrays(modes)
        assert_allclose(f, [5.0 / (2 * np.pi)] * 2, rtol=1e-14)
        assert_allclose(z, [0.6, 0.8], rtol=1e-14)
    assert lin.modes() == modal_parameters(A)


@pytest.mark.parametrize("bad", [np.ones((2, 3)), np.array([[np.nan, 0], [0, 1]]), np.ones(3)])
def test_modal_parameters_rejects_bad_matrix(bad):
    with pytest.raises(PilotdynError, match="A_continuous"):
        modal_parameters(bad)


# ------------------------------------------------------------------------ identification

def test_noise_free_poles_within_one_percent(experiment):
    _, u, y, _ = experiment
    model = identify_state_space(u, y, FS, order=4)
    assert model.order == 4 and model.dt == pytest.approx(1 / FS)
    # required: 1 % in frequency, 0.01 in damping; measured ~1e-4 % and 1e-6
    assert_poles_close(model.poles(), MODES_BRIEF, rtol_frequency=0.01, atol_damping=0.01)
    assert_poles_close(model.poles(), MODES_BRIEF, rtol_frequency=1e-4, atol_damping=1e-4)


@pytest.mark.parametrize("modes", [MODES_BRIEF, MODES_TABLE7, MODES_TABLE10],
                         ids=["brief", "table7", "table10"])
def test_noise_free_exact_without_mean_removal(modes):
    # the data come from a zero initial state, so without centring they are exactly
    # those of a 4th-order model and the identification is exact to rounding
    rng = np.random.default_rng(7)
    system = two_dof_base_excited(modes)
    u = band_limited_noise(int(DURATION * FS), rng)
    y, truth = simulate(system, u)
    model = identify_state_space(u, y, FS, remove_mean=False)
    assert_poles_close(model.poles(), modes, rtol_frequency=1e-7, atol_damping=1e-7)
    f = np.linspace(0.5, 20.0, 40)
    H_true = truth.frequency_response(f)
    assert_allclose(model.frequency_response(f), H_true, rtol=0, atol=1e-7 * np.abs(H_true).max())


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_poles_with_five_percent_output_noise(experiment, seed):
    _, u, y, _ = experiment
    rng = np.random.default_rng(seed)
    y_noisy = y + 0.05 * y.std() * rng.standard_normal(y.size)
    model = identify_state_space(u, y_noisy, FS)
    # stated bound: 2 % in frequency, 0.02 in damping; measured over 20 seeds at most
    # 0.29 % and 0.002 (docs/subspace.md)
    assert_poles_close(model.poles(), MODES_BRIEF, rtol_frequency=0.02, atol_damping=0.02)


def test_state_sequence_method_noise_free(experiment):
    _, u, y, _ = experiment
    model = identify_state_space(u, y, FS, method="state-sequence")
    assert_poles_close(model.poles(), MODES_BRIEF, rtol_frequency=0.01, atol_damping=0.01)


def test_multichannel_input_and_output(experiment):
    _, u, y, truth = experiment
    rng = np.random.default_rng(5)
    u2 = np.column_stack([u, band_limited_noise(u.size, rng)])   # second input unused
    y2 = np.column_stack([y, 2.0 * y])
    model = identify_state_space(u2, y2, FS, remove_mean=False)
    assert (model.n_inputs, model.n_outputs) == (2, 2)
    assert_poles_close(model.poles(), MODES_BRIEF, rtol_frequency=1e-5, atol_damping=1e-5)
    H = model.frequency_response([1.0, 3.7, 7.2])
    assert H.shape == (3, 2, 2)
    H_true = truth.frequency_response([1.0, 3.7, 7.2])
    assert_allclose(H[:, 0, 0], H_true, rtol=1e-5)
    assert_allclose(H[:, 1, 0], 2 * H_true, rtol=1e-5)
    assert_allclose(H[:, :, 1], 0.0, atol=1e-6 * np.abs(H_true).max())


def test_economy_svd_matches_stock_nfoursid(experiment):
    # guards the override of nfoursid's private state-sequence step
    import pandas as pd

    from pilotdyn.validation.subspace import _nfoursid_class
    _, u, y, _ = experiment
    frame = pd.DataFrame({"u": u[:1500] / u.std(), "y": y[:1500] / y.std()})
    results = []
    for cls in _nfoursid_class():
        n4sid = cls(frame, output_columns=["y"], input_columns=["u"], num_block_rows=10)
        n4sid.subspace_identification()
        ss, _ = n4sid.system_identification(rank=4)
        results.append(StateSpaceModel(ss.a, ss.b, ss.c, ss.d, 1 / FS))
    stock, economy = results
    assert_allclose(np.sort_complex(economy.discrete_poles),
                    np.sort_complex(stock.discrete_poles), rtol=1e-9)
    f = np.linspace(0.5, 20, 10)
    assert_allclose(economy.frequency_response(f), stock.frequency_response(f), rtol=1e-8)


def test_simulate_reproduces_the_record(experiment):
    _, u, y, truth = experiment
    assert_allclose(truth.simulate(u), y, rtol=0, atol=1e-12 * np.abs(y).max())
    model = identify_state_space(u, y, FS)
    assert fit_percent(y, model.simulate(u)) > 99.9


# ------------------------------------------------------------------------ model object

def test_model_is_immutable(experiment):
    truth = experiment[3]
    with pytest.raises(AttributeError):
        truth.dt = 0.1
    with pytest.raises(ValueError):
        truth.A[0, 0] = 1.0


def test_model_rejects_inconsistent_matrices():
    with pytest.raises(PilotdynError, match="B"):
        StateSpaceModel(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.zeros((1, 1)), 0.01)
    with pytest.raises(PilotdynError, match="dt"):
        StateSpaceModel(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)), 0.0)


def test_continuous_poles_and_real_negative_discrete_pole():
    dt = 0.01
    model = StateSpaceModel(np.diag([0.5, -0.5]), np.ones((2, 1)), np.ones((1, 2)),
                            np.zeros((1, 1)), dt)
    s = np.sort_complex(model.continuous_poles)
    assert_allclose(s, [np.log(0.5) / dt, np.log(0.5) / dt + 1j * np.pi / dt])
    f, z = as_arrays(model.poles())
    assert_allclose(f[0], abs(np.log(0.5)) / dt / (2 * np.pi))
    assert_allclose(z[0], 1.0)
    assert f[1] >= 1 / (2 * dt)            # at or above the Nyquist frequency
    with pytest.raises(PilotdynError, match="negative real axis"):
        model.to_continuous()


def test_to_continuous_inverts_zero_order_hold():
    system = two_dof_base_excited(MODES_BRIEF)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete(system, 1 / FS, method="zoh")
    cont = StateSpaceModel(Ad, Bd, Cd, Dd, 1 / FS).to_continuous()
    for got, want in zip(cont, system):
        assert_allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())


def test_identified_model_to_continuous_matches_analytic_frf():
    rng = np.random.default_rng(11)
    system = two_dof_base_excited(MODES_BRIEF)
    u = band_limited_noise(int(DURATION * FS), rng)
    y, _ = simulate(system, u, method="zoh")
    cont = identify_state_space(u, y, FS, remove_mean=False).to_continuous()
    assert_poles_close(modal_parameters(cont.A), MODES_BRIEF, rtol_frequency=1e-7,
                       atol_damping=1e-7)
    f = np.linspace(0.5, 20, 30)
    A, B, C, D = cont
    H = np.array([(C @ np.linalg.solve(2j * np.pi * fk * np.eye(4) - A, B) + D)[0, 0] for fk in f])
    H_true = continuous_frf(system, f)
    assert_allclose(H, H_true, rtol=0, atol=1e-6 * np.abs(H_true).max())


# ------------------------------------------------------------------------ H1 estimate

def test_h1_matches_analytic_frf_where_coherent(experiment):
    system, u, y, _ = experiment
    rng = np.random.default_rng(3)
    y_noisy = y + 0.05 * y.std() * rng.standard_normal(y.size)
    nperseg = 1024
    f, H, coh = frequency_response_h1(u, y_noisy, FS, nperseg=nperseg)
    assert f.shape == H.shape == coh.shape == (nperseg // 2 + 1,)
    assert_allclose(f[1] - f[0], FS / nperseg)
    band = (f >= 1.0) & (f <= 12.0) & (coh > 0.9)
    assert band.sum() > 40
    error = np.abs(H[band] - continuous_frf(system, f[band])) / np.abs(continuous_frf(system, f[band]))
    # normalised random error of |H1| (Bendat & Piersol): sqrt(1 - γ²) / (|γ| sqrt(2 n_d)),
    # n_d = 10 half-overlapping segments; allowance 2 % for leakage and the hold.
    # Measured over 24 records (clean and 5 % noise): error <= 0.02 + 3.5 random errors.
    n_segments = (y.size - nperseg) // (nperseg // 2) + 1
    random_error = np.sqrt(1 - coh[band]) / np.sqrt(coh[band] * 2 * n_segments)
    assert np.all(error <= 0.02 + 5 * random_error)
    assert np.median(error) < 0.03


def test_h1_default_segment_length(experiment):
    _, u, y, _ = experiment
    f, H, coh = frequency_response_h1(u, y, FS)
    assert f.size == 1024 // 2 + 1          # 6000 samples -> 1024 (largest 2^k <= N/4)
    assert np.all((coh >= 0) & (coh <= 1))


# ------------------------------------------------------------------------ fit

def test_fit_percent_identity_mean_and_channels():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(500)
    assert fit_percent(y, y) == pytest.approx(100.0)
    assert fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0, abs=1e-12)
    assert fit_percent(y, y + 0.1 * rng.standard_normal(500)) < 100.0
    assert fit_percent(y, -y) < 0.0
    y2 = np.column_stack([y, 3 * y + 1])
    assert_allclose(fit_percent(y2, np.column_stack([y, np.full(500, y2[:, 1].mean())])),
                    [100.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------------ export

def test_state_space_to_dict_is_json_and_round_trips(experiment):
    truth = experiment[3]
    d = json.loads(json.dumps(state_space_to_dict(truth)))
    assert set(d) >= {"A", "B", "C", "D", "dt", "continuous", "poles"}
    assert_allclose(np.array(d["A"]), truth.A)
    assert d["dt"] == pytest.approx(1 / FS)
    back = StateSpaceModel(d["A"], d["B"], d["C"], d["D"], d["dt"])
    assert_allclose(back.frequency_response([3.7]), truth.frequency_response([3.7]))
    assert_poles_close([Mode(**p) for p in d["poles"]], MODES_BRIEF, 1e-9, 1e-9)
    assert_allclose(np.array(d["continuous"]["A"]), truth.to_continuous().A)


def test_to_control(experiment):
    control = pytest.importorskip("control")
    truth = experiment[3]
    sys_ = to_control(truth)
    assert isinstance(sys_, control.StateSpace)
    assert sys_.dt == pytest.approx(1 / FS)
    assert_allclose(np.sort_complex(sys_.poles()), np.sort_complex(truth.discrete_poles))


# ------------------------------------------------------------------------ bad inputs

@pytest.fixture(scope="module")
def short_signals():
    rng = np.random.default_rng(1)
    return rng.standard_normal(2000), rng.standard_normal(2000)


@pytest.mark.parametrize("kwargs, match", [
    (dict(y=np.zeros(1999)), "u and y must have the same number of samples"),
    (dict(y="nan"), "y contains 1 NaN"),
    (dict(u="inf"), "u contains 1 NaN or infinite"),
    (dict(order=0), "order must be at least 1"),
    (dict(order=2.5), "order must be an integer"),
    (dict(block_rows=2), "block_rows must be at least"),
    (dict(sample_rate_hz=-1.0), "sample_rate_hz must be finite and positive"),
    (dict(u=np.ones(2000)), "u column 0 is constant"),
    (dict(u=np.ones((2000, 2, 2))), "u must have shape"),
    (dict(method="pem"), "method must be one of"),
])
def test_identify_rejects_bad_arguments(short_signals, kwargs, match):
    u, y = short_signals
    args = dict(u=u, y=y, sample_rate_hz=FS, order=4)
    for key in ("u", "y"):
        if isinstance(kwargs.get(key), str):
            bad = args[key].copy()
            bad[10] = np.nan if kwargs[key] == "nan" else np.inf
            kwargs = {**kwargs, key: bad}
    args.update(kwargs)
    with pytest.raises(PilotdynError, match=match):
        identify_state_space(**args)


def test_identify_rejects_too_short_record(short_signals):
    u, y = short_signals
    with pytest.raises(PilotdynError, match="u and y are too short: 50 samples"):
        identify_state_space(u[:50], y[:50], FS, block_rows=10)


@pytest.mark.parametrize("call, match", [
    (lambda u, y: frequency_response_h1(u, y[:-1], FS), "same number of samples"),
    (lambda u, y: frequency_response_h1(u, y, FS, nperseg=4096), "nperseg must not exceed"),
    (lambda u, y: frequency_response_h1(u, y, 0.0), "sample_rate_hz"),
    (lambda u, y: frequency_response_h1(u[:, None, None], y, FS), "u must have shape"),
    (lambda u, y: frequency_response_h1(np.column_stack([u, np.ones_like(u)]), y, FS), "u column 1 is constant"),
    (lambda u, y: fit_percent(u, y[:-1]), "y_model must have the shape"),
    (lambda u, y: fit_percent(np.ones(10), np.ones(10)), "y_measured is constant"),
    (lambda u, y: fit_percent(u, np.where(np.arange(u.size) == 3, np.nan, y)), "y_model contains"),
])
def test_other_functions_reject_bad_arguments(short_signals, call, match):
    with pytest.raises(PilotdynError, match=match):
        call(*short_signals)


# ------------------------------------------- long records: decimation, order choice, flags

def test_long_record_decimated_order_chosen_poles_known():
    """A long, finely sampled record (300 s at 1 kHz, 300 000 samples) of the reference
    system, 2 % white noise on the output: decimated to the 0.2-15 Hz band (by 16, to
    62.5 Hz), the order from the singular values is the true 4 and both modes come back
    within 0.5 % and 0.01, stable across orders. Undecimated, the same record would need a
    (300 000 x 400) QR (default 150 block rows at 1 kHz)."""
    fs = 1000.0
    rng = np.random.default_rng(7)
    system = two_dof_base_excited(MODES_BRIEF)
    u = band_limited_noise(int(300 * fs), rng, fs=fs)
    y, _ = simulate(system, u, fs=fs)
    y = y + 0.02 * y.std() * rng.standard_normal(y.size)
    ident = identify_modes(u, y, fs, f_max_hz=15.0)
    assert ident.decimation == 16 and ident.sample_rate_hz == pytest.approx(62.5)
    assert ident.order == 4 and ident.order_source == "Hankel singular values"
    assert_poles_close(ident.poles, MODES_BRIEF, rtol_frequency=5e-3, atol_damping=0.01)
    assert all(p.stable_across_orders and not p.unstable for p in ident.poles)
    assert ident.singular_values[3] / ident.singular_values[4] > 10.0
    assert set(ident.diagram) == set(range(1, 13))
    d = ident.to_dict()
    assert d["order"] == 4 and d["decimation"] == 16 and len(d["poles"]) == 2
    json.dumps(d)


def test_order_given_and_artefacts_marked(experiment):
    """Asked for 6 states on a 4-state record, the two extra poles are not stable across
    orders (or unstable) while the true modes are."""
    _, u, y, _ = experiment
    ident = identify_modes(u, y + 1e-3 * y.std() * np.random.default_rng(1).standard_normal(y.size),
                           FS, order=6, f_max_hz=15.0)
    assert ident.order == 6 and ident.order_source == "given"
    true = [p for p in ident.poles if any(abs(p.frequency_hz - f) < 0.01 * f for f, _ in MODES_BRIEF)]
    assert len(true) == 2 and all(p.stable_across_orders for p in true)
    others = [p for p in ident.poles if p not in true]
    assert others and all((not p.stable_across_orders) or p.unstable for p in others)
    # the one mode type: the poles of a model carry no check, the identified ones do, and
    # their JSON form says so (docs/validation.md) and reads back to the same Mode
    assert all(isinstance(p, Mode) and p.checked for p in ident.poles)
    assert not any(p.checked for p in ident.model.poles())
    assert set(ident.model.poles()[0].to_dict()) == {"frequency_hz", "damping_ratio"}
    for p in ident.poles:
        d = p.to_dict()
        assert d["unstable"] == (p.damping_ratio < 0) and Mode.from_dict(d) == p
        assert p.flags() == ("" if p.stable_across_orders else "*") + ("!" if p.unstable else "")
    assert Mode(1.0, -0.1).flags() == "" and Mode(1.0, -0.1, True).flags() == "!"


def test_input_matrices_with_an_unstable_mode_on_a_long_record():
    """An unstable A (|z| = 1.001) over 100 000 samples: B and D still come out exactly from
    the leading samples instead of overflowing (LAPACK DLASCL, 'could not be identified')."""
    from pilotdyn.validation.subspace import _input_matrices_least_squares

    rng = np.random.default_rng(3)
    A = np.array([[1.001, 0.0], [0.0, 0.9]])
    B = np.array([[0.5], [1.0]])
    C = np.array([[1.0, 2.0]])
    D = np.array([[0.1]])
    n = 100_000
    u = rng.standard_normal((n, 1))
    n_ok = 20_000                                         # growth 1.001^20000 = 5e8: finite
    _, y_head, _ = signal.dlsim((A, B, C, D, 1.0), u[:n_ok])
    y = np.vstack([y_head, rng.standard_normal((n - n_ok, 1))])   # junk where it would overflow
    B_hat, D_hat = _input_matrices_least_squares(A, C, u, y)
    assert_allclose(B_hat, B, rtol=1e-6)
    assert_allclose(D_hat, D, rtol=1e-6)


def test_decimation_factor_and_record():
    assert decimation_factor(200.0, 17.0) == 2           # 200 / (4 x 17) = 2.9
    assert decimation_factor(1000.0, 15.0) == 16
    assert decimation_factor(1000.0, 11.0) == 21         # 22 has the prime 11: 21 = 3 x 7
    assert decimation_factor(100.0, 40.0) == 1
    t = np.arange(20_000) / 1000.0
    x = np.column_stack([np.sin(2 * np.pi * 3.0 * t), np.sin(2 * np.pi * 200.0 * t)])
    d = decimate_record(x, 16)                            # 62.5 Hz: 3 Hz kept, 200 Hz removed
    assert d.shape == (1250, 2)
    mid = slice(100, -100)
    assert_allclose(d[mid, 0], x[::16][mid, 0], atol=5e-3)   # pass-band ripple 0.4 %
    assert np.abs(d[mid, 1]).max() < 1e-3
    with pytest.raises(PilotdynError, match="prime factor"):
        decimate_record(x, 11)


def test_multiple_input_h1_separates_correlated_inputs():
    """Two partly correlated inputs through two known filters: the multiple-input H1 gives
    each filter's response (single-input H1 would mix them), multiple coherence ~1."""
    rng = np.random.default_rng(5)
    n = 60_000
    a = band_limited_noise(n, rng)
    b = 0.6 * a + band_limited_noise(n, rng)
    s1 = signal.cont2discrete(two_dof_base_excited(MODES_BRIEF), 1 / FS, method="foh")
    s2 = signal.cont2discrete(two_dof_base_excited(MODES_TABLE10), 1 / FS, method="foh")
    y = signal.dlsim(s1[:4] + (1 / FS,), a)[1][:, 0] + signal.dlsim(s2[:4] + (1 / FS,), b)[1][:, 0]
    est = frequency_response_h1(np.column_stack([a, b]), y, FS, nperseg=1024)
    assert est.response.shape == (513, 2)
    sel = (est.frequency_hz > 1.0) & (est.frequency_hz < 12.0)
    for j, s in enumerate((s1, s2)):
        _, h = signal.dfreqresp(s[:4] + (1 / FS,), w=2 * np.pi * est.frequency_hz[sel] / FS)
        err = np.abs(est.response[sel, j] / h - 1.0)
        assert np.median(err) < 0.02, j
    assert np.median(est.coherence[sel]) > 0.99 and est.coherence[sel].min() > 0.85  # leakage at the modes
