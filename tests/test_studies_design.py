"""Experiment design (issue 15, item 3): D-optimal choice of collective positions."""

import tomllib

import numpy as np
from conftest import short

from pilotdyn.cli import main
from pilotdyn.io.scenario import load_scenario
from pilotdyn.studies.design import design_records, write_design


def test_design_determines_what_one_record_cannot(tmp_path):
    s = short("table12-xyz", duration=6.0)
    d = design_records(s, "lvo-bias", 3, level="low", place_pilot_check=False)
    assert d.criterion == "D-optimal" and len(d.chosen) == 3
    assert np.all(np.isinf(d.single_record_stderr) | (d.single_record_stderr > d.predicted_stderr))
    assert np.all(np.isfinite(d.predicted_stderr))
    # distinct, reachable postures with a plausible elbow
    keys = {(round(c.elevation, 6), tuple(np.round(c.hinge, 6))) for c in d.chosen}
    assert len(keys) == 3 and all(20 <= c.elbow_deg <= 140 for c in d.chosen)
    files = write_design(d, s, tmp_path / "D", "lvo-bias")
    assert [f.name for f in files] == ["record-1.toml", "record-2.toml", "record-3.toml", "design.json"]
    rec = load_scenario(files[0])                   # a complete scenario simulate accepts
    c = d.chosen[0]
    assert np.isclose(rec.model.cockpit.collective.elevation, c.elevation)
    assert np.allclose(rec.model.cockpit.collective.hinge, c.hinge)
    assert rec.test.law.kind == s.test.law.kind and np.allclose(rec.test.law.values, s.test.law.values)
    seeds = {tomllib.loads(f.read_text())["excitation"]["seed"] for f in files[:3]}
    assert len(seeds) == 3
    # each record's excitation is chosen among the candidates and written so simulate plays it
    from pilotdyn.studies.design import EXCITATIONS

    assert len(d.excitations) == 3 and all(e in EXCITATIONS for e in d.excitations)
    for f, (axes, weights) in zip(files[:3], d.excitations):
        ex = load_scenario(f).test.excitation
        assert ex.axes == axes and np.allclose(ex.weights, weights)
    assert set(d.excitation_covariances) >= {"xyz", "y", "z"}
    info = __import__("json").loads(files[-1].read_text())
    assert all("excitation" in r for r in info["records"]) and "xyz" in info["excitations"]
    # the folder is never overwritten
    assert main(["design", "--preset", "table12-xyz", "--law", "lvo-bias", "--records", "2",
                 "--no-placement", "-o", str(tmp_path / "D")]) == 2
