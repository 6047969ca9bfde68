"""The plain command's route (issue 16, item 1): chosen from the file's noise record, printed,
recorded, overridden by explicit options; the paper's noisy bounds for the plain command.

The 20-seed figures are bench/plain.py's (docs/identification.md); here 2 seeds.
"""

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import mechanism_of

from pilotdyn.cli import main
from pilotdyn.estimation.reconstruction import ReconstructionWeights
from pilotdyn.estimation.route import EQUILIBRIUM_CAVEAT, choose_route
from pilotdyn.estimation.weights import residual_weights
from pilotdyn.simulation.measurement import apply_measurement_noise


@pytest.fixture(scope="module")
def records(table6_short):
    _, exact = table6_short
    exact = apply_measurement_noise(exact, "none", 0)
    return {"exact": exact,
            "arm-pose": apply_measurement_noise(exact, "low", 1, channels="arm-pose"),
            "all": apply_measurement_noise(exact, "low", 1, channels="all"),
            "measured": replace(apply_measurement_noise(exact, "low", 1, channels="all"), noise={})}


def test_route_from_the_noise_record(records):
    r = choose_route(records["exact"], "lvi-bias", excitation_band=(0.2, 10.0))
    assert (r.label, r.weights, r.method) == ("ID+KIN", "default", "power-balance")
    r = choose_route(records["arm-pose"], "lvi-bias", excitation_band=(0.2, 10.0))
    assert (r.label, r.weights, r.epsilon, r.method) == ("ID+KIN+RI", "noise-record", 0.02,
                                                         "power-balance-equilibrium")
    assert r.rate_crossover_hz == pytest.approx(0.05)
    assert EQUILIBRIUM_CAVEAT in r.text() and "co-contraction" in r.text()
    r = choose_route(records["all"], "lvi-bias", excitation_band=(0.2, 10.0))
    assert (r.label, r.weights) == ("ID+KIN", "noise-record") and "noisy gyroscopes" in r.text()
    r = choose_route(records["measured"], "lvi-bias")
    assert (r.label, r.weights, r.method) == ("ID+KIN", "residuals", "power-balance-equilibrium")
    assert "assumption" in r.text()
    # a law without preload: the preload treatment does not arise
    assert choose_route(records["arm-pose"], "lvi").method == "power-balance"


def test_route_never_reads_the_truth(records):
    for rec in records.values():
        assert choose_route(rec, "lvi-bias") == choose_route(replace(rec, truth=None), "lvi-bias")


def test_explicit_options_override_and_are_recorded(records):
    r = choose_route(records["arm-pose"], "lvi-bias", motion="direct", method="power-balance",
                     rate_crossover_hz=0.0)
    assert (r.label, r.method, r.rate_crossover_hz) == ("ID", "power-balance", None)
    assert r.forced == ("--motion direct", "--rate-integration 0", "--method power-balance")
    r = choose_route(records["exact"], "lvi-bias", noise_weights="high", rate_crossover_hz=0.1)
    assert (r.weights, r.epsilon, r.rate_crossover_hz) == ("level", 0.1, 0.1)


def test_accelerations_option_of_the_gyro_motion(records, tmp_path):
    from pilotdyn.errors import PilotdynError

    r = choose_route(records["exact"], "lvi-bias", motion="gyro", accelerations="accelerometers")
    assert r.accelerations == "accelerometers" and "--accelerations accelerometers" in r.forced
    assert "accelerations from the accelerometers" in r.text() and "0.25 mm" in r.text()
    assert r.to_dict()["accelerations"] == "accelerometers"
    assert choose_route(records["exact"], "lvi-bias", motion="gyro").accelerations == "gyroscopes"
    with pytest.raises(PilotdynError, match="give --motion gyro"):
        choose_route(records["exact"], "lvi-bias", accelerations="accelerometers")
    with pytest.raises(PilotdynError, match="must be one of"):
        choose_route(records["exact"], "lvi-bias", motion="gyro", accelerations="both")
    # the mounting is fitted in the record when the import estimated it; a record too short for
    # that says so
    from pilotdyn.errors import ExperimentFileError
    from pilotdyn.estimation.route import route_motion
    from pilotdyn.io.scenario import parse_scenario

    exp = records["exact"]
    mech = parse_scenario(exp.scenario).model.build_mechanism()
    g = np.asarray(exp.truth.gravity, dtype=float)
    assert route_motion(mech, exp, r, g).source.endswith("+acc")       # a simulated file's mounting: no fit
    imported = replace(exp, alignment={"mounting_deg": {"upper_arm": 0.7, "forearm": 0.7}})
    assert "after an in-record fit" in choose_route(imported, "lvi-bias", motion="gyro",
                                                    accelerations="accelerometers").text()
    with pytest.raises(ExperimentFileError, match="too short for the mounting fit"):
        route_motion(mech, imported, r, g)


def test_residual_weights_follow_the_residuals(table6_short, records):
    """Each group's weight is the inverse mean square of its first-pass residual; a group
    given explicitly is kept."""
    scenario, _ = table6_short
    mech = mechanism_of(scenario)
    g = np.array([0.0, 0.0, -9.80665])
    w, motion = residual_weights(mech, records["measured"], g, first=ReconstructionWeights(position=5.0),
                                 keep=("position",))
    assert w.position == 5.0
    from pilotdyn.estimation.reconstruction import reconstruct

    first = reconstruct(mech, records["measured"], ReconstructionWeights(position=5.0), gravity=g)
    for group in ("collective", "orientation", "angular_velocity", "acceleration"):
        assert getattr(w, group) == pytest.approx(1.0 / first.fit_rms[group] ** 2)
    assert motion.source == "kinematic"


@pytest.mark.parametrize("case, bound", [("table14", 10.0), ("table16", 25.0)])
@pytest.mark.slow
def test_plain_command_meets_the_papers_noisy_bounds(tmp_path, capsys, case, bound):
    """``pilotdyn simulate --preset CASE --noise-seed S`` then ``pilotdyn identify EXP --law
    lvi-bias -o R.json``, nothing else: the mean error over 2 seeds of every k and r is
    within the bound (20 seeds, bench/plain.py: 0.45 % and 1.6 %); the former default route
    misses it by far."""
    errors = []
    for seed in (11, 12):
        exp, res = tmp_path / f"e{seed}.h5", tmp_path / f"r{seed}.json"
        assert main(["simulate", "--preset", case, "--noise-seed", str(seed), "-o", str(exp)]) == 0
        capsys.readouterr()
        assert main(["identify", str(exp), "--law", "lvi-bias", "-o", str(res)]) == 0
        out = capsys.readouterr().out
        assert out.startswith("route ID+KIN+RI")
        doc = json.loads(res.read_text())
        assert doc["route"]["label"] == "ID+KIN+RI" and doc["method"] == "power-balance-equilibrium"
        assert doc["route"]["forced"] == []
        errors.append([p["error_percent"] for p in doc["parameters"] if p["name"] != "m0"])
    mean = np.mean(errors, axis=0)
    print(case, mean)
    assert np.max(np.abs(mean)) <= bound
    if case != "table16":
        return
    # the former default (free preload, no rate integration, default weights) on the last seed
    assert main(["identify", str(exp), "--law", "lvi-bias", "--method", "power-balance", "--noise-weights",
                 "none", "--rate-integration", "0", "-o", str(tmp_path / "old.json")]) == 0
    old = json.loads((tmp_path / "old.json").read_text())
    assert max(abs(p["error_percent"]) for p in old["parameters"] if p["name"] != "m0") > 10 * bound
