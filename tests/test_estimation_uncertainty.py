"""estimation/uncertainty.py: the alignment's and the sensor noise's parts of the standard errors
go through the same estimator as the record's own fit (``--inertia estimate`` included)."""

import json

import numpy as np
import pytest
from conftest import short

from pilotdyn.cli import main
from pilotdyn.estimation.body_uncertainty import DEFAULT_BODY_UNCERTAINTY
from pilotdyn.estimation.identification import METHODS
from pilotdyn.estimation.inertia import prior_stderr
from pilotdyn.estimation.route import choose_route, route_motion
from pilotdyn.estimation.uncertainty import alignment_inputs, noise_draw, perturb_alignment
from pilotdyn.io.arm_model import arm_model_of_experiment, with_mounts
from pilotdyn.io.hdf5 import read_experiment


def test_inertia_estimate_propagates_through_its_own_fit(tmp_path):
    """An imported record (export-measured, realistic sensors) of a body the estimator does not
    have (forearm 8 % heavier, upper-arm centre of mass 6 % nearer the shoulder), identified with
    --inertia estimate: RESULT.json's clock-offset part is the central difference of fits with the
    inertial factors estimated (not that of the nominal-body fit, which differs by up to 2.4 times
    on this record), and its noise part the spread of two such fits on the two noise draws."""
    text = short("table6", duration=8.0).text.replace("duration = 30.0", "duration = 8.0")
    scen = tmp_path / "s.toml"
    scen.write_text(text + "\n[model_error]\nforearm = { mass = 1.08 }\nupper_arm = { com = 0.94 }\n")
    h5, rig, imported, out = (tmp_path / n for n in ("e.h5", "set", "m.h5", "r.json"))
    assert main(["simulate", str(scen), "-o", str(h5)]) == 0
    assert main(["export-measured", str(h5), "-o", str(rig)]) == 0
    assert main(["import", str(rig / "metadata.toml"), "-o", str(imported)]) == 0
    assert main(["identify", str(imported), "--law", "lvi-bias", "--inertia", "estimate", "--noise-draws", "2",
                 "--bootstrap", "0", "-o", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["inertia"]["mode"] == "estimate"

    # the same record, route and prior as the command's, fitted here by hand
    exp = read_experiment(imported)
    arm = arm_model_of_experiment(exp, imported)
    exp, mech, g = with_mounts(exp, arm, imported), arm.mechanism, np.asarray(arm.gravity, dtype=float)
    route = choose_route(exp, "lvi-bias")
    prior = prior_stderr(DEFAULT_BODY_UNCERTAINTY)

    def fit(record, inertia):
        motion = route_motion(mech, record, route, g, None, progress=False)
        return METHODS[route.method](mech, motion, "lvi-bias", g, inertia=inertia).law.values

    clock = next(i for i in alignment_inputs(exp) if i.group == "clock")
    d_est, d_nom = (0.5 * np.abs(fit(perturb_alignment(exp, clock, clock.sigma), f)
                                 - fit(perturb_alignment(exp, clock, -clock.sigma), f)) for f in (prior, None))
    reported = np.array(r["alignment_uncertainty"]["stderr_by_input_group"]["clock"])
    kr = [i for i, p in enumerate(r["parameters"]) if p["name"] in ("k", "r")]
    assert np.allclose(reported, d_est, rtol=1e-9, atol=0.0)
    assert np.max(np.abs(d_nom[kr] / d_est[kr] - 1.0)) > 0.2          # the choice matters here
    noise = np.abs(fit(noise_draw(exp, 0), prior) - fit(noise_draw(exp, 1), prior)) / np.sqrt(2.0)
    assert np.allclose([p["stderr_noise"] for p in r["parameters"]], noise, rtol=1e-9, atol=0.0)
