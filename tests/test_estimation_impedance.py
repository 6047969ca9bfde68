"""The arm's impedance on its independent coordinates (collective, grip): issue 15 item 2."""

import json

import numpy as np
import pytest
from conftest import mechanism_of, short

from pilotdyn.cli import main
from pilotdyn.estimation.impedance import (
    REDUCED_COORDINATES,
    collective_impedance,
    identify_impedance,
    impedance_of_law,
    reduced_configuration,
    tangent_map,
)
from pilotdyn.estimation.reconstruction import motion_from_truth, reconstruct
from pilotdyn.model.dynamics import gravity_vector, imposed_law
from pilotdyn.model.linearization import linearize
from pilotdyn.simulation.measurement import apply_measurement_noise
from pilotdyn.simulation.run import run_scenario


def test_tangent_map_is_the_derivative_of_the_closure(table6_short):
    s, _ = table6_short
    mech = mechanism_of(s)
    N = tangent_map(mech, mech.q0())
    assert REDUCED_COORDINATES == ("collective", "grip")
    assert np.allclose(N[[7, 6]], np.eye(2))
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        dq = (reduced_configuration(mech, e) - reduced_configuration(mech, -e)) / (2 * h)
        assert np.allclose(dq, N[:, j], atol=1e-7)
    assert np.max(np.abs(mech.closure_jacobian(mech.q0()) @ N)) < 1e-12


@pytest.mark.parametrize("name", ["table6", "table12-xyz"])
def test_reduced_model_has_the_modes_of_the_constrained_linearisation(name):
    """K_z (Hessian of the potential on the closure), R_z and M_z give the eigenvalues of the
    finite-difference linearisation of the constrained forward dynamics (an independent route)."""
    s = short(name)
    mech = mechanism_of(s)
    law = imposed_law(mech, s.test.law, s.test.gravity)
    K, R, M = impedance_of_law(mech, law, s.test.gravity)
    assert np.allclose(K, K.T) and np.all(np.linalg.eigvalsh(K) > 0)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, R)]])
    mine = np.sort_complex(np.linalg.eigvals(A))
    ref = np.sort_complex(np.linalg.eigvals(linearize(mech, s.test.law, s.test.gravity).A))
    assert np.allclose(mine, ref, rtol=1e-5)


def test_gravity_and_preload_add_a_geometric_stiffness(table6_short):
    s, _ = table6_short
    mech = mechanism_of(s)
    K0, R0, _ = impedance_of_law(mech, s.test.law, np.zeros(3))
    Kg, Rg, _ = impedance_of_law(mech, imposed_law(mech, s.test.law, gravity_vector(True)), gravity_vector(True))
    N = tangent_map(mech, mech.q0())[:6]
    assert np.allclose(K0, N.T @ (s.test.law.stiffness[:, None] * N), rtol=1e-6)   # N^T K N without loads
    assert np.allclose(R0, Rg)
    assert np.max(np.abs(Kg - K0)) > 0.01 * np.max(np.abs(K0))


def test_collective_impedance_is_the_condensed_dynamic_stiffness():
    K = np.array([[200.0, 50.0], [50.0, 110.0]])
    R = np.array([[3.5, 1.8], [1.8, 3.9]])
    kc, rc = collective_impedance(K, R)
    w = 1e-4
    Z = K + 1j * w * R
    zc = Z[0, 0] - Z[0, 1] * Z[1, 0] / Z[1, 1]
    assert kc == pytest.approx(zc.real, rel=1e-6)
    assert rc == pytest.approx(zc.imag / w, rel=1e-4)


def test_impedance_from_the_exact_motion(table6_short):
    s, exp = table6_short
    mech = mechanism_of(s)
    imp = identify_impedance(mech, motion_from_truth(exp))
    d = imp.to_dict(mech, exp.truth.law, exp.truth.gravity)
    # what is left is the motion's nonlinearity (the fit is linear in z about q0)
    assert d["largest_error_percent"] < 0.5
    assert abs(d["error_percent"]["collective"]["stiffness"]) < 0.5


def test_band_limited_equations_leave_the_impedance_and_remove_the_noise_above_the_band(table6_short):
    """Every term of the equations low-passed alike leaves the unknowns where they were (the
    exact motion: the same impedance within 0.3 % of each entry's scale), while the noise the
    differentiated accelerations carry above the excitation goes: the derivative of white
    noise (a differentiated rate's, growing with frequency up to the anti-alias cut-off at 0.4
    times the sample rate), of the accelerations' RMS, scatters the entries; band-limited at
    the excitation's band the fit sees the residual of the band only (the two equations'
    weights are the inverse of their residual RMS) and the entries scatter less."""
    from dataclasses import replace

    from scipy.signal import butter, sosfiltfilt

    from pilotdyn.estimation.smoother import excitation_band

    s, exp = table6_short
    mech = mechanism_of(s)
    exact = motion_from_truth(exp)
    band = excitation_band(exact.time, exact.seat_acceleration)
    assert 18.0 < band < 30.0                               # a 0.2-10 Hz displacement: ~24 Hz of acceleration
    whole = identify_impedance(mech, exact, order="first")
    banded = identify_impedance(mech, exact, order="first", band_hz=band, weighting="none")
    for key in ("stiffness", "damping"):
        a, b = getattr(whole, key), getattr(banded, key)
        assert np.max(np.abs(a - b)) < 3e-3 * np.max(np.abs(a)), key
    # the motion's own band is the default
    assert np.allclose(identify_impedance(mech, replace(exact, band_hz=band), order="first", weighting="none").stiffness,
                       banded.stiffness)
    rng = np.random.default_rng(3)
    sos = butter(4, 0.4 * exp.sample_rate, fs=exp.sample_rate, output="sos")
    spread = {None: [], band: []}
    residual = {None: [], band: []}
    for _ in range(3):
        noise = np.gradient(sosfiltfilt(sos, rng.standard_normal(exact.a.shape), axis=0), axis=0)
        noise *= np.sqrt(np.mean(exact.a**2, axis=0)) / np.sqrt(np.mean(noise**2, axis=0))
        noisy = replace(exact, a=exact.a + noise)
        for b in spread:
            imp = identify_impedance(mech, noisy, order="first", band_hz=b, weighting="none")
            residual[b].append(imp.residual_rms)
            spread[b].append(np.r_[(imp.stiffness - whole.stiffness).ravel() / np.max(np.abs(whole.stiffness)),
                                   (imp.damping - whole.damping).ravel() / np.max(np.abs(whole.damping))])
    rms = {b: float(np.sqrt(np.mean(np.square(v)))) for b, v in spread.items()}
    assert rms[band] < 0.85 * rms[None], rms
    assert np.all(np.mean(residual[band], axis=0) < 0.5 * np.mean(residual[None], axis=0)), residual
    with pytest.raises(Exception, match="impedance band must be between 0 and"):
        identify_impedance(mech, exact, band_hz=0.6 * exp.sample_rate, weighting="none")
    # a record the band's ends leave too short for the fit is one message
    k = exact.time < exact.time[0] + 2.1
    short_motion = replace(exact, time=exact.time[k], q=exact.q[k], v=exact.v[k], a=exact.a[k],
                           seat_acceleration=exact.seat_acceleration[k])
    with pytest.raises(Exception, match="band-limit's 0.5 s at either end"):
        identify_impedance(mech, short_motion, band_hz=band, weighting="none")


def test_impedance_within_2_percent_at_low_noise_where_the_joint_law_fails():
    """lvo-bias under gravity, every channel noisy at `low`, 12 s of xyz: the 6 + 6 joint values
    are not determined, the 3 + 3 reduced ones are (instrumental variables)."""
    s = short("table12-xyz", duration=12.0)
    exact = run_scenario(s, progress=False)
    mech = mechanism_of(s)
    noisy = apply_measurement_noise(exact, "low", 3, channels="all")
    motion = reconstruct(mech, noisy, gravity=exact.truth.gravity)
    imp = identify_impedance(mech, motion)
    d = imp.to_dict(mech, exact.truth.law, exact.truth.gravity)
    assert imp.method == "reduced-equations-iv"
    assert d["largest_error_percent"] < 2.0
    err = np.abs(np.array(d["error_percent"]["stiffness"]))
    se = 100 * np.array(d["stiffness_stderr"]) / np.abs(np.diag(d["imposed"]["stiffness"])).max()
    assert np.all(err < 4 * se + 0.05)       # the standard errors are not far too small


def test_identify_writes_the_impedance(tmp_path):
    import pilotdyn.io.scenario as sc

    scen = tmp_path / "s.toml"
    scen.write_text(sc.load_preset("table6").text.replace("duration = 30.0", "duration = 4.0"))
    exp_path = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(exp_path)]) == 0
    out = tmp_path / "r.json"
    assert main(["identify", str(exp_path), "--law", "lvi-bias", "-o", str(out)]) == 0
    imp = json.loads(out.read_text())["impedance"]
    assert imp["coordinates"] == ["collective", "grip"]
    for key in ("stiffness", "damping", "stiffness_stderr", "damping_stderr"):
        assert np.array(imp[key]).shape == (2, 2)
    assert imp["largest_error_percent"] < 0.5


def test_seat_acceleration_from_the_position_channel():
    """The instruments' input: the second derivative of the measured seat position agrees with the
    excitation's exact acceleration (the analytic trigonometric polynomial) to a few per cent of
    its RMS, and its noise at high is a fraction of the accelerometer's (independent channels)."""
    from pilotdyn.estimation.impedance import seat_acceleration_from_position
    from pilotdyn.simulation.excitation import SeatExcitation, seat_motion
    from pilotdyn.simulation.noise import add_vector_noise

    m = seat_motion(SeatExcitation(axes="xyz", seed=3), 20.0, 0.005)
    a = seat_acceleration_from_position(m.time, m.position)
    inner = slice(20, -20)
    err = np.sqrt(np.mean((a - m.acceleration)[inner] ** 2, axis=0)) / np.sqrt(np.mean(m.acceleration**2, axis=0))
    assert np.all(err < 0.03), err
    noisy, _ = add_vector_noise(m.position, 0.10, 200.0, np.random.default_rng(0), 5.0)
    an = seat_acceleration_from_position(m.time, noisy)
    noise = np.sqrt(np.mean((an - a)[inner] ** 2, axis=0))
    assert np.all(noise < 0.05 * np.sqrt(np.mean(m.acceleration**2, axis=0)))   # the accelerometer's: 0.10


def test_noise_weighted_fit_is_exact_on_the_exact_motion_and_steadier_on_a_noisy_one():
    """``weighting="noise"`` (the gyroscope motion's default): every term of each equation
    weighted per frequency alike leaves the unknowns where they are (the exact motion: within
    1 % of each entry's scale), and on a motion whose collective coordinate carries a sensor's
    white angle noise (5e-6 rad/sqrt(Hz), its rate and acceleration that noise's derivatives)
    and whose grip coordinate is integrated gyroscope noise (0.1 deg/s/sqrt(Hz)) -- the noise
    model the weights assume, but drawn here, not by the export -- the damping scatters far
    less over 6 draws than with every frequency weighted alike."""
    from dataclasses import replace

    from scipy.interpolate import make_interp_spline

    from pilotdyn.estimation.smoother import excitation_band
    from pilotdyn.io.scenario import load_preset, parse_scenario

    exp = run_scenario(load_preset("table6").with_test(duration=30.0), progress=False)
    mech = parse_scenario(exp.scenario).model.build_mechanism()
    full = motion_from_truth(exp)
    k = slice(None, None, 2)                                       # the 100 Hz of an Xsens record
    exact = replace(full, time=full.time[k], q=full.q[k], v=full.v[k], a=full.a[k],
                    seat_acceleration=full.seat_acceleration[k])
    band = excitation_band(exact.time, exact.seat_acceleration)
    K, R, _ = impedance_of_law(mech, exp.truth.law, exp.truth.gravity)
    truth = np.array([K[0, 0], K[0, 1], K[1, 1], R[0, 0], R[0, 1], R[1, 1]])

    def entries(imp):
        return np.array([imp.stiffness[0, 0], imp.stiffness[0, 1], imp.stiffness[1, 1],
                         imp.damping[0, 0], imp.damping[0, 1], imp.damping[1, 1]])

    # a trace of noise so that the weights are defined (the exact motion has none above its band)
    rng = np.random.default_rng(0)
    t, rate = exact.time, 1.0 / float(np.median(np.diff(exact.time)))
    N = tangent_map(mech, mech.q0())
    on_exact = identify_impedance(mech, replace(exact, band_hz=band), weighting="noise")
    assert on_exact.method == "reduced-equations-iv-noise-weighted"
    scale = np.r_[np.full(3, np.max(np.abs(K))), np.full(3, np.max(np.abs(R)))]
    assert np.all(np.abs(entries(on_exact) - truth) < 0.01 * scale), entries(on_exact) - truth
    errors = {"none": [], "noise": []}
    for _ in range(6):
        angle = make_interp_spline(t, rng.normal(0.0, 5e-6 * np.sqrt(rate / 2), t.size), k=5)
        rate_g = make_interp_spline(t, rng.normal(0.0, np.radians(0.1) * np.sqrt(rate / 2), t.size), k=5)
        x_g = rate_g.antiderivative()(t)
        x_g -= np.linspace(x_g[0], x_g[-1], t.size)
        dz = np.column_stack([angle(t), x_g])
        dv = np.column_stack([angle(t, 1), rate_g(t)])
        da = np.column_stack([angle(t, 2), rate_g(t, 1)])
        noisy = replace(exact, q=exact.q + dz @ N.T, v=exact.v + dv @ N.T, a=exact.a + da @ N.T, band_hz=band)
        for w in errors:
            errors[w].append(100 * (entries(identify_impedance(mech, noisy, order="first", weighting=w)) - truth)
                             / np.abs(truth))
    rms = {w: np.sqrt(np.mean(np.square(e), axis=0)) for w, e in errors.items()}
    assert rms["noise"][3] < 0.3 * rms["none"][3], rms               # R[00]
    assert rms["noise"][4] < 0.8 * rms["none"][4], rms               # R[01]
    assert rms["noise"][1] < 1.2 * rms["none"][1], rms               # K[01]: no worse
    with pytest.raises(Exception, match="impedance weighting must be 'none' or 'noise'"):
        identify_impedance(mech, exact, weighting="magic")
    with pytest.raises(Exception, match="needs the motion's band"):
        identify_impedance(mech, exact, weighting="noise")
