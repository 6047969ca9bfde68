"""Validation: re-simulation, subspace poles, feedthrough, report (issue: validation)."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import mechanism_of, short
from numpy.testing import assert_allclose

from pilotdyn.cli import main
from pilotdyn.estimation.identification import identify_power_balance
from pilotdyn.estimation.reconstruction import reconstruct
from pilotdyn.model.linearization import linearize, match_modes
from pilotdyn.simulation.run import run_scenario
from pilotdyn.validation.resimulation import (
    load_feedthrough,
    modes_of_response,
    poles_of_response,
    validate,
)


@pytest.fixture(scope="module")
def table6_identified():
    s = short("table6", duration=12.0)
    exp = run_scenario(s, progress=False)
    mech = mechanism_of(s)
    motion = reconstruct(mech, exp, gravity=exp.truth.gravity)
    return s, exp, mech, identify_power_balance(mech, motion, "lvi-bias", exp.truth.gravity)


def test_table6_cl2_resimulation_and_poles(table6_identified):
    s, exp, mech, ident = table6_identified
    v = validate(mech, exp, ident.law, exp.truth.gravity, imposed=exp.truth.law)
    print("fit", v.fit_percent, "poles", v.poles)
    assert not v.diverged
    assert v.fit_percent >= 99.5
    assert v.axes == ("z",) and v.subspace["identified"]["order"] == v.subspace["imposed"]["order"]
    assert len(v.poles["identified"]) == len(v.poles["imposed"]) >= 1
    for (f_0, z_0, *_), (f_i, z_i, *_) in match_modes(v.poles["imposed"], v.poles["identified"]).pairs:
        assert abs(f_i - f_0) <= 0.01 * f_0
        assert abs(z_i - z_0) <= 0.01


def test_subspace_poles_agree_with_the_linearised_mechanism(table6_identified):
    """The collective mode: N4SID of the noise-free response against eigenvalues.

    The second mode of this mechanism (the hand turning on the handle, near 12.8 Hz with
    zeta = 0.4) lies beyond the 0.2-10 Hz excitation and is heavily damped; the heave
    response to the collective barely shows it and the subspace model is not asked to.
    """
    s, exp, mech, _ = table6_identified
    keep = exp.time >= 1.0
    ident = modes_of_response(exp.seat_acceleration[keep, 2], exp.collective_angle[keep], exp.sample_rate)
    measured = poles_of_response(exp.seat_acceleration[keep, 2], exp.collective_angle[keep], exp.sample_rate)
    assert measured == [(p.frequency_hz, p.damping_ratio) for p in ident.poles]
    lin = [m for m in linearize(mech, s.test.law, s.test.gravity).modes() if m.damping_ratio < 1.0]
    print("N4SID", ident.poles, "order", ident.order, ident.singular_values[:5], "linearised", lin)
    assert len(lin) == 2 and lin[1].frequency_hz > 10.0
    assert ident.order_source == "Hankel singular values" and ident.order <= 3 and ident.decimation >= 2
    collective_mode = lin[0]
    best = min(ident.poles, key=lambda p: abs(p.frequency_hz - collective_mode.frequency_hz))
    assert abs(best.frequency_hz - collective_mode.frequency_hz) <= 0.01 * collective_mode.frequency_hz
    assert abs(best.damping_ratio - collective_mode.damping_ratio) <= 0.01
    assert best.stable_across_orders and not best.unstable
    # every other pole of the chosen model is an artefact and is marked as one
    for p in ident.poles:
        if p is not best:
            assert not p.stable_across_orders or p.unstable or p.frequency_hz < 0.1, p


def test_feedthrough_frequency_response_matches_the_data(table6_identified):
    s, exp, mech, ident = table6_identified
    v = validate(mech, exp, ident.law, exp.truth.gravity)
    sel = (v.frequency_hz > 0.5) & (v.frequency_hz < 10.0) & (v.coherence > 0.95)
    assert v.frf_data.shape == v.frf_model.shape == (v.frequency_hz.size, 1)
    ratio = np.abs(v.frf_model[sel, 0] / v.frf_data[sel, 0])
    assert np.median(np.abs(ratio - 1.0)) < 0.02


@pytest.fixture(scope="module")
def validated(table6_identified, tmp_path_factory):
    """Folder written by ``pilotdyn validate`` on the Table 6 CL2 identification."""
    s, exp, mech, ident = table6_identified
    from pilotdyn.io.files import write_json
    from pilotdyn.io.hdf5 import write_experiment

    tmp_path = tmp_path_factory.mktemp("validate")
    exp_path = tmp_path / "e.h5"
    write_experiment(exp_path, exp)
    res = tmp_path / "r.json"
    write_json(res, ident.to_dict(exp.truth.law))
    out = tmp_path / "val"
    assert main(["validate", str(res), str(exp_path), "-o", str(out)]) == 0
    return out


def test_validate_command_writes_json_figures_statespace_report(table6_identified, validated):
    s, exp, mech, ident = table6_identified
    out = validated
    data = json.loads((out / "validation.json").read_text())
    assert data["diverged"] is False and data["fit_percent"] >= 99.5
    assert {"measured", "identified", "imposed"} <= set(data["poles"])
    assert all({"frequency_hz", "damping_ratio", "stable_across_orders", "unstable"} == set(p)
               for p in data["poles"]["measured"])
    assert data["inputs"] == ["seat_acceleration_z"] and "axis x, y left out" in data["inputs_note"]
    assert data["subspace"]["measured"]["order_source"] == "Hankel singular values"
    freqs = [p["frequency_hz"] for p in data["poles"]["measured"]]
    assert freqs == sorted(freqs)
    for name in ("collective.png", "bode.png", "report.html", "feedthrough.json", "collective.csv"):
        assert (out / name).stat().st_size > 0
    page = (out / "report.html").read_text()
    assert "Power dissipated by the identified dampings" in page and "correlated" in page
    series = np.loadtxt(out / "collective.csv", delimiter=",", skiprows=1)
    assert_allclose(series[:, 1], exp.collective_angle)
    keep = series[:, 0] >= 1.0
    y, yh = series[keep, 1], series[keep, 2]
    assert_allclose(100 * (1 - np.linalg.norm(y - yh) / np.linalg.norm(y - y.mean())), data["fit_percent"], rtol=1e-9)
    model = load_feedthrough(out / "feedthrough.json")
    control = pytest.importorskip("control")
    assert isinstance(model, control.StateSpace)
    lin = linearize(mech, ident.law, exp.truth.gravity, preload="law")
    assert_allclose(np.sort_complex(model.poles()), np.sort_complex(np.linalg.eigvals(lin.A)), rtol=1e-9)


def test_diverging_resimulation_is_reported_not_tabulated(table6_identified, tmp_path, capsys):
    s, exp, mech, _ = table6_identified
    from pilotdyn.io.files import write_json
    from pilotdyn.io.hdf5 import write_experiment
    from pilotdyn.model.laws import JointLaw

    bad = JointLaw("lvi-bias", np.r_[99.1, 0.991, 0, 0, -50.0, 0.035, 0, -40.0, 0.04, 0, 0, 0])
    v = validate(mech, exp, bad, exp.truth.gravity)
    assert v.diverged and v.fit_percent is None and v.resimulated is None and v.reason
    assert "identified" not in v.poles
    exp_path = tmp_path / "e.h5"
    write_experiment(exp_path, exp)
    res = tmp_path / "r.json"
    d = {"law": bad.kind, "method": "power-balance", "motion": "kinematic", "residual_rms": 0.0,
         "condition_number": 1.0, "parameters": [
             {"joint": p.joint, "coordinate": p.coordinate, "name": p.name, "unit": p.unit,
              "value": float(x), "stderr": 0.0, "flags": []} for p, x in zip(bad.parameters, bad.values)]}
    write_json(res, d)
    out = tmp_path / "val"
    assert main(["validate", str(res), str(exp_path), "-o", str(out)]) != 0
    assert "diverged" in capsys.readouterr().err
    data = json.loads((out / "validation.json").read_text())
    assert data["diverged"] is True and data["fit_percent"] is None and data["reason"]


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/run installs it)")
def test_report_renders_in_headless_chromium(validated, tmp_path):
    out = validated
    dom = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000", "--dump-dom",
         (out / "report.html").as_uri()], capture_output=True, text=True, timeout=120).stdout
    assert 'data-figures-loaded="2"' in dom  # both figures decoded and laid out
    assert "Identified parameters" in dom and "fit of the collective rotation" in dom


def test_noise_pole_tables_are_reported_or_marked_diverged():
    from pilotdyn.studies.noise_study import run_noise_case
    from pilotdyn.studies.paper import format_noise_poles, noise_poles

    study = run_noise_case("table14", seeds=1, duration=6.0, workers=1)
    poles = noise_poles(study)
    assert poles["imposed"]
    for route in ("ID", "ID+KIN"):
        r = poles[route]
        assert (r["diverged"] and r["reason"] and r["poles"] is None) or \
            (not r["diverged"] and r["fit_percent"] is not None and r["poles"])
    text = format_noise_poles("table14", poles)
    assert text.startswith("Table 15")


@pytest.fixture(scope="module")
def xyz_validated():
    """Table 12 XYZ (seat excited on x, y and z), 30 s, validated with the imposed law."""
    s = short("table12-xyz", duration=30.0)
    exp = run_scenario(s, progress=False)
    mech = mechanism_of(s)
    return s, exp, mech, validate(mech, exp, exp.truth.law, s.test.gravity)


def test_multi_axis_validation_uses_every_axis_against_the_linearised_mechanism(xyz_validated):
    """Independent reference: the linearised mechanism's per-axis responses
    (LinearModel.frequency_response(axis=...)). The multiple-input H1 of each axis and the
    MIMO N4SID model both follow them where the data are coherent."""
    s, exp, mech, v = xyz_validated
    assert not v.diverged and v.axes == ("x", "y", "z")
    assert v.frf_data.shape == v.frf_model.shape == (v.frequency_hz.size, 3)
    lin = linearize(mech, s.test.law, s.test.gravity)
    f = v.frequency_hz
    sel = (f > 0.5) & (f < 8.0) & (v.coherence > 0.95)
    assert sel.sum() > 25                     # of 38 bins (0.2 Hz resolution)
    ref = np.column_stack([lin.frequency_response(f[sel], axis=j) for j in range(3)])
    scale = np.abs(ref).max(axis=1)       # the y response is ~35 times smaller than x and z
    keep = exp.time >= 1.0
    ident = modes_of_response(exp.seat_acceleration[keep], exp.collective_angle[keep], exp.sample_rate)
    assert ident.model.n_inputs == 3
    H = ident.model.frequency_response(f[sel])[:, 0, :]
    for j in range(3):
        assert_allclose(v.frf_model[sel, j], ref[:, j], rtol=1e-6)
        # H1 from ~10 Welch averages of 3 inputs: 2.7-3.2 % (measured); N4SID: 0.07-0.15 %
        for est, bound in ((v.frf_data[sel, j], 0.05), (H[:, j], 0.005)):
            assert np.median(np.abs(est - ref[:, j]) / scale) < bound, j
            if j != 1:
                assert np.median(np.abs(est / ref[:, j] - 1.0)) < bound, j
    collective = min(lin.modes(), key=lambda m: m.frequency_hz)
    best = min(v.poles["measured"], key=lambda p: abs(p.frequency_hz - collective.frequency_hz))
    assert best.frequency_hz == pytest.approx(collective.frequency_hz, rel=0.01)
    assert best.damping_ratio == pytest.approx(collective.damping_ratio, abs=0.01)
    assert v.to_dict()["inputs"] == ["seat_acceleration_x", "seat_acceleration_y", "seat_acceleration_z"]
    assert "MIMO" in v.inputs_note() and "left out" not in v.inputs_note()
    assert np.array(v.state_space["B"]).shape == (4, 3)


def test_bode_phases_share_one_branch(xyz_validated):
    """The data's phase is put on the model's branch: no whole turns between them, even
    where the raw phase of the data jumps (the reported fault: multiples of 360 deg)."""
    from pilotdyn.report.plots import bode_phases

    s, exp, mech, v = xyz_validated
    f = v.frequency_hz
    band = (f > 0.2) & (f < 20.0)
    good = v.coherence[band] > 0.9
    for j in (0, 2):   # the y response, 35 times smaller, is estimated to +-100 % (see above)
        ph_data, ph_model = bode_phases(v.frf_data[band, j], v.frf_model[band, j], good)
        gap = np.abs(ph_data - ph_model)[good]
        assert np.median(gap) < 5.0 and gap.max() < 90.0, j
    # without a model: unwrapped over the coherent points only
    w = np.linspace(0.1, 10, 400)
    H = 1.0 / (1j * w) ** 3                              # phase -270 deg throughout
    coherent = np.ones(w.size, bool)
    coherent[100:120] = False
    noisy = H.copy()
    noisy[100:120] *= np.exp(1j * np.linspace(0, 6 * np.pi, 20))  # incoherent points spin
    ph, none = bode_phases(noisy, None, coherent)
    assert none is None and np.isnan(ph[100:120]).all()
    assert np.ptp(ph[coherent]) < 1e-9
