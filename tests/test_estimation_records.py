"""One law from several records (issue 15, item 4): k and r common to them, each record's preload its own."""

import json

import numpy as np
import pytest
from conftest import mechanism_of, postures

from pilotdyn.cli import main
from pilotdyn.estimation.reconstruction import motion_from_truth
from pilotdyn.estimation.records import identify_records, impedance_design
from pilotdyn.estimation.impedance import impedance_of_law
from pilotdyn.model.dynamics import gravity_vector
from pilotdyn.simulation.run import run_scenario


@pytest.fixture(scope="module")
def four_records():
    out = []
    for s in postures():
        out.append((s, run_scenario(s, progress=False), mechanism_of(s)))
    return out


def test_the_law_maps_onto_each_records_impedance(four_records):
    """A p + known (the linear map of impedance_design) equals the impedance of the imposed law
    computed from the potential on the closure, at every posture."""
    for s, exp, mech in four_records:
        law = exp.truth.law
        A, known, m0 = impedance_design(mech, "lvo-bias", gravity_vector(True))
        assert np.allclose(m0, law.preload)               # the simulator's minimum-norm preload
        K, R, _ = impedance_of_law(mech, law, gravity_vector(True))
        pred = A @ law.values + known
        iu = np.triu_indices(2)
        assert np.allclose(pred, np.r_[K[iu], R[iu]], rtol=1e-5, atol=1e-6 * np.abs(K).max())


def test_four_postures_determine_the_orthotropic_law(four_records):
    mechs = [m for _, _, m in four_records]
    motions = [motion_from_truth(e) for _, e, _ in four_records]
    # exact motion: the second-order impedance fit by default (the first-order model's own error,
    # 0.4 % per record on these 6 s, is amplified by the stack)
    res = identify_records(mechs, motions, "lvo-bias", gravity_vector(True))
    first = identify_records(mechs, motions, "lvo-bias", gravity_vector(True), impedance_order="first")
    assert all(i.method.endswith("-linear") for i in first.impedances)
    assert not any(i.method.endswith("-linear") for i in res.impedances)
    truth = four_records[0][1].truth.law
    ref = np.array([truth.parameter_value(p) for p in res.parameters])
    err = 100 * (res.values - ref) / ref
    assert np.all(np.abs(err) < 3.0), dict(zip([p.label for p in res.parameters], err.round(2)))
    assert res.identifiability.condition_number < 100
    # one posture alone determines 3 + 3 combinations of the 6 + 6: singular to rounding
    one = identify_records(mechs[:1], motions[:1], "lvo-bias", gravity_vector(True))
    assert one.identifiability.condition_number > 1e6
    assert any("undetermined_combination" in f for f in one.flags)


def test_the_body_models_part_covers_a_wrong_forearm(four_records):
    """The estimator's body has a 10 % heavier forearm than the one that made the records: the
    stack's own standard errors (exact motion) do not cover the error it makes, the propagated
    body-model part (10 % on each inertial quantity, central differences) does."""
    from pilotdyn.estimation.body_uncertainty import body_sensitivity, perturbed_mechanism

    wrong = [perturbed_mechanism(m, {("forearm", "mass"): 1.10}) for _, _, m in four_records]
    motions = [motion_from_truth(e) for _, e, _ in four_records]
    g = gravity_vector(True)
    res = identify_records(wrong, motions, "lvo-bias", g)
    truth = four_records[0][1].truth.law
    ref = np.array([truth.parameter_value(p) for p in res.parameters])
    err = np.abs(res.values - ref)
    assert np.any(err > 3 * res.stderr)                    # the fit alone is overconfident
    sens = body_sensitivity(lambda ms: identify_records(ms, motions, "lvo-bias", g).values, wrong, 0.10)
    total = np.hypot(res.stderr, sens.stderr)
    assert np.all(err < 1.96 * total), dict(zip([p.label for p in res.parameters], (err / total).round(2)))


def test_identify_several_files(tmp_path):
    import pilotdyn.io.scenario as sc

    text = sc.load_preset("table12").text.replace("duration = 30.0", "duration = 4.0")
    files = []
    for i, extra in enumerate(["", "\n[cockpit.collective]\nelevation_deg = 50.0\n"]):
        p = tmp_path / f"s{i}.toml"
        p.write_text(text + extra)
        h5 = tmp_path / f"e{i}.h5"
        assert main(["simulate", str(p), "-o", str(h5)]) == 0
        files.append(str(h5))
    out = tmp_path / "r.json"
    assert main(["identify", *files, "--law", "lvi-bias", "-o", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["method"] == "impedance-stack" and len(res["records"]) == 2
    assert [p["name"] for p in res["parameters"]] == ["k", "r"] * 3
    assert "minimum-norm" in res["preload_assumption"]
    # the body model's part (default --body-uncertainty 0.10) is in every standard error
    assert res["body_uncertainty"]["fraction"] == 0.10
    for p in res["parameters"]:
        assert p["stderr"] == pytest.approx(np.hypot(p["stderr_fit"], p["stderr_model"]), rel=1e-9)
        assert p["stderr_model"] > 0
    out_none = tmp_path / "r_none.json"
    assert main(["identify", *files, "--law", "lvi-bias", "-o", str(out_none), "--body-uncertainty", "none"]) == 0
    res_none = json.loads(out_none.read_text())
    assert "body_uncertainty" not in res_none and "stderr_model" not in res_none["parameters"][0]
    assert [p["value"] for p in res_none["parameters"]] == [p["value"] for p in res["parameters"]]
    bad = tmp_path / "bad.json"
    assert main(["identify", files[0], str(tmp_path / "missing.h5"), "--law", "lvo", "-o", str(bad)]) == 2
    assert not bad.exists()


def noisy_motions(records, level="low", seed=1):
    """Reconstructed motions and measured seat positions of ``records`` [(scenario, experiment,
    mechanism)] with noise on every channel (an independent draw per record)."""
    from pilotdyn.estimation.reconstruction import reconstruct
    from pilotdyn.simulation.measurement import apply_measurement_noise

    motions, seats = [], []
    for r, (s, exp, mech) in enumerate(records):
        noisy = apply_measurement_noise(exp, level, 100 * seed + r, s.test.noise.cutoff, "all")
        motions.append(reconstruct(mech, noisy, gravity=gravity_vector(True)))
        seats.append(noisy.seat_position)
    return motions, seats


def test_records_without_cocontraction_are_consistent(four_records):
    """Noisy records of one law: the stack's chi-square stays under the chi-square quantile of its
    degrees of freedom (4 records x 6 entries - 12 parameters)."""
    from scipy.stats import chi2

    mechs = [m for _, _, m in four_records]
    motions, seats = noisy_motions(four_records)
    res = identify_records(mechs, motions, "lvo-bias", gravity_vector(True), seat_positions=seats)
    assert res.dof == 12 and np.isclose(res.chi2_threshold, chi2.ppf(0.99, 12) / 12)
    assert res.reduced_chi2 < res.chi2_threshold and not any("records_inconsistent" in f for f in res.flags)
    d = res.to_dict()
    assert d["records_consistent"] and d["consistency_test"]["dof"] == 12


def test_a_common_cocontraction_is_estimated_or_said_undetermined(four_records):
    """cocontraction='common' adds six moments: with four records the stiffness part is square
    (12 entries, 6 k + 6 moments), so what it cannot determine carries large standard errors
    and the flag, never a silently wrong value."""
    mechs = [m for _, _, m in four_records]
    motions, seats = noisy_motions(four_records)
    res = identify_records(mechs, motions, "lvo-bias", gravity_vector(True), seat_positions=seats,
                           cocontraction="common")
    truth = four_records[0][1].truth.law
    ref = np.array([truth.parameter_value(p) for p in res.parameters])
    assert res.dof == 6 and res.cocontraction is not None and res.cocontraction[0].shape == (6,)
    for p, v, e, f, t in zip(res.parameters, res.values, res.stderr, res.flags, ref):
        assert abs(v - t) < 4 * e                                 # within its standard error
        if abs(v - t) > 0.25 * t:
            assert "poorly_identifiable" in f, p.label
    d = res.to_dict()
    assert "co-contraction" in d["preload_assumption"] and len(d["cocontraction"]["value"]) == 6
