"""Co-contraction: a self-equilibrated preload added to the minimum-norm one (issue 15, item 5)."""

import numpy as np
import pytest

from pilotdyn.errors import ScenarioError
from pilotdyn.estimation.impedance import identify_impedance, impedance_of_law
from pilotdyn.estimation.reconstruction import motion_from_truth
from pilotdyn.io.scenario import load_preset, parse_scenario
from pilotdyn.model.dynamics import gravity_vector, imposed_law
from pilotdyn.simulation.run import run_scenario

CC = "cocontraction = { shoulder = [3.0, -2.0, 2.0], elbow = 1.5, wrist = [1.0, -1.0] }\n"


def _with_cc(name="table12-xyz"):
    text = load_preset(name).text.replace('kind = "lvo"\n', 'kind = "lvo"\n' + CC)
    assert CC in text
    return parse_scenario(text.replace("duration = 30.0", "duration = 6.0"), "test")


def test_the_cocontraction_keeps_the_posture_an_equilibrium():
    s = _with_cc()
    assert np.allclose(s.test.cocontraction, [3, -2, 2, 1.5, 1, -1])
    mech = s.model.build_mechanism()
    law = imposed_law(mech, s.test.law, gravity_vector(True), s.test.cocontraction)
    plain = imposed_law(mech, s.test.law, gravity_vector(True))
    extra = law.preload - plain.preload
    N = mech.null_space(mech.q0())[:6]
    assert np.max(np.abs(N.T @ extra)) < 1e-12              # self-equilibrated: no load on the dofs
    assert np.linalg.norm(extra) > 1.0
    exp = run_scenario(s.with_test(excitation=s.test.excitation.__class__(axes="z", rms_acceleration=1e-9, seed=1)),
                       progress=False)
    assert np.max(np.abs(exp.truth.q)) < 1e-8                 # q = 0 stays at rest without excitation
    assert np.allclose(exp.truth.law.preload, law.preload)


def test_the_impedance_carries_the_cocontractions_geometric_stiffness():
    s = _with_cc()
    mech = s.model.build_mechanism()
    exp = run_scenario(s, progress=False)
    imp = identify_impedance(mech, motion_from_truth(exp))
    d = imp.to_dict(mech, exp.truth.law, exp.truth.gravity)
    assert d["largest_error_percent"] < 0.5
    K0, _, _ = impedance_of_law(mech, imposed_law(mech, s.test.law, gravity_vector(True)), gravity_vector(True))
    assert np.max(np.abs(imp.stiffness - K0)) > 0.02 * np.max(np.abs(K0))


@pytest.mark.parametrize("value, message", [("{ knee = 1 }", "not a joint"), ("{ elbow = [1, 2] }", "1 number"),
                                            ("3", "must be a table")])
def test_bad_cocontraction_names_the_field(value, message):
    text = load_preset("table12").text.replace('kind = "lvo"\n', f'kind = "lvo"\ncocontraction = {value}\n')
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(text, "test")


def test_a_cocontraction_unlike_the_minimum_norm_preload_is_flagged_on_the_stack():
    """Four postures, each with a co-contraction: the shared stiffnesses cannot absorb the
    records' different geometric stiffnesses, the stack's chi-square says so."""
    import sys
    from pathlib import Path

    from pilotdyn.estimation.records import identify_records
    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import postures

    from test_estimation_records import noisy_motions

    scs = [s.with_test(cocontraction=np.array([3, -2, 2, 1.5, 1, -1.0])) for s in postures()]
    recs = [(s, run_scenario(s, progress=False), s.model.build_mechanism()) for s in scs]
    motions, seats = noisy_motions(recs)                    # low noise on every channel
    res = identify_records([m for *_, m in recs], motions, "lvo-bias", gravity_vector(True), seat_positions=seats)
    assert res.reduced_chi2 > res.chi2_threshold
    assert all("records_inconsistent" in f for p, f in zip(res.parameters, res.flags) if p.name == "k")
    assert not any("records_inconsistent" in f for p, f in zip(res.parameters, res.flags) if p.name == "r")
