"""What the arm's impedance needs of the collective sensor and the excitation (issue 17, item 5):
virtual measured records through the import and the plain route, and what pilotdyn design
reports of them."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pilotdyn.cli import main
from pilotdyn.io.scenario import load_preset
from pilotdyn.studies.impedance_requirements import ENTRIES, impedance_requirements, sensor_label

PRESETS = Path(__file__).resolve().parents[1] / "src" / "pilotdyn" / "presets"


@pytest.fixture(scope="module")
def requirements():
    # 12 s of table6: the 12-bit rig's collective sensor and an exact one, the same 2 seeds
    return impedance_requirements(load_preset("table6"), "lvi-bias", seeds=2,
                                  sensors=((12, 0.005), (0, 0.0)), amplitudes=(1.0,), duration=12.0,
                                  progress=False)


def test_the_collective_sensor_limits_the_off_diagonal(requirements):
    r = requirements
    assert r.errors.shape == (1, 2, 2, 6) and np.all(np.isfinite(r.errors))
    i = {e: j for j, e in enumerate(ENTRIES)}
    # the diagonal is the collective sensor's least concern: within 6 % with either
    for s in range(2):
        for e in ("K[00]", "K[11]", "R[00]", "R[11]"):
            assert abs(r.mean[0, s, i[e]]) < 6.0, (s, e, r.mean[0, s])
    # the off-diagonal's scatter is the 12-bit sensor's (the same seeds: every other error alike)
    for e in ("K[01]", "R[01]"):
        assert r.sd[0, 0, i[e]] > 3.0 * r.sd[0, 1, i[e]], (e, r.sd[0])
    # the exact sensor leaves the off-diagonal's stiffness within the target on one record
    assert r.rms[0, 1, i["K[01]"]] < 5.0


def test_the_information_limit_falls_with_the_collective_sensor_and_bounds_the_fit(requirements):
    r = requirements
    i = {e: j for j, e in enumerate(ENTRIES)}
    assert r.bound.shape == r.errors.shape and np.all(np.isfinite(r.bound)) and np.all(r.bound > 0)
    # the off-diagonal's limit is the 12-bit sensor's: several times the exact sensor's
    for e in ("K[01]", "R[01]"):
        assert r.bound_sd[0, 0, i[e]] > 3.0 * r.bound_sd[0, 1, i[e]], (e, r.bound_sd[0])
    # and no fit beats it: the errors' RMS over the seeds is not far below it (2 seeds: RMS
    # of two draws; a bound 3 times above what the fit does would be no bound)
    assert np.all(r.rms[0, 0, [i["K[01]"], i["R[01]"]]] > r.bound_sd[0, 0, [i["K[01]"], i["R[01]"]]] / 3.0)
    assert np.array_equal(r.records_at_bound, np.maximum(1, np.ceil((r.bound_sd / 5.0) ** 2)).astype(int))
    doc = json.loads(json.dumps(r.to_dict()))
    assert doc["table"][0]["bound_sd_percent"]["R[01]"] == pytest.approx(r.bound_sd[0, 0, i["R[01]"]])
    line = next(line for line in r.lines() if "information limit of one record" in line)
    assert f"R[01] {r.records_at_bound[0, 0, i['R[01]']]} records" in line


def test_the_tables_follow_from_the_errors(requirements):
    r = requirements
    rms = np.sqrt(np.mean(r.errors**2, axis=2))
    sd = r.errors.std(axis=2, ddof=1)
    assert np.allclose(r.rms, rms) and np.allclose(r.sd, sd)
    assert np.array_equal(r.records, np.maximum(1, np.ceil((sd / 5.0) ** 2)).astype(int))
    labels = [sensor_label(*s) for s in r.sensors]
    assert labels == ["12 bits, 0.005 deg", "exact"]
    for j, e in enumerate(ENTRIES):
        ok = rms[0, :, j] <= 5.0
        want = labels[0] if ok.all() else (labels[1] if ok[1] else None)
        assert r.needed[1.0][e] == want
    doc = json.loads(json.dumps(r.to_dict()))
    assert doc["seeds"] == 2 and doc["duration_s"] == 12.0 and len(doc["table"]) == 2
    assert doc["table"][0]["collective_sensor"] == labels[0] and doc["imperfections"]["collective_bits"] == 12
    assert any("R[01]" in line for line in r.lines())
    # the records the coarsest sensor needs for a 5 % standard error of the mean, on the screen
    line = next(line for line in r.lines() if "standard error, with the 12 bits, 0.005 deg sensor" in line)
    assert f"R[01] {r.records[0, 0, ENTRIES.index('R[01]')]}" in line


def test_bad_requests_are_refused():
    from pilotdyn.errors import PilotdynError

    with pytest.raises(PilotdynError, match="at least 1 seed"):
        impedance_requirements(load_preset("table6"), "lvi-bias", seeds=0)
    with pytest.raises(PilotdynError, match="must be positive"):
        impedance_requirements(load_preset("table6"), "lvi-bias", amplitudes=(1.0, -2.0))


def test_design_reports_the_impedance_requirements(tmp_path, capsys):
    text = (PRESETS / "table6.toml").read_text()
    scen = tmp_path / "short.toml"
    scen.write_text(text.replace("duration = 30.0", "duration = 10.0", 1))
    assert "duration = 10.0" in scen.read_text()
    assert main(["design", str(scen), "--law", "lvi-bias", "--records", "1", "--no-placement",
                 "--sensor-requirements", "0", "--impedance-requirements", "1", "--impedance-amplitudes", "1",
                 "-o", str(tmp_path / "D")]) == 0
    doc = json.loads((tmp_path / "D" / "design.json").read_text())["impedance_requirements"]
    assert doc["seeds"] == 1 and doc["duration_s"] == 10.0
    assert [t["collective_sensor"] for t in doc["table"]] == ["12 bits, 0.005 deg", "14 bits, 0.0015 deg",
                                                             "16 bits, 0.0005 deg", "exact"]
    assert all(math.isfinite(v) for t in doc["table"] for v in t["rms_percent"].values())
    # each record's information limit, the coarsest sensor's the largest on the off-diagonal
    limits = [t["bound_sd_percent"]["R[01]"] for t in doc["table"]]
    assert all(v > 0 for v in limits) and limits[0] == max(limits)
    assert all(t["records_at_bound"]["R[01]"] >= 1 for t in doc["table"])
    out = capsys.readouterr().out
    assert "per collective sensor" in out and "information limit of one record" in out
    assert (tmp_path / "D" / "impedance-requirements.png").stat().st_size > 10_000
    # a bad rig file is refused before any work, naming it
    assert main(["design", str(scen), "--law", "lvi-bias", "--records", "1", "--no-placement",
                 "--imperfections", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "E")]) != 0
    assert "missing.toml" in capsys.readouterr().err and not (tmp_path / "E").exists()
    with pytest.raises(SystemExit) as exc:
        main(["design", str(scen), "--law", "lvi-bias", "--records", "1", "--impedance-amplitudes", "1,0",
              "-o", str(tmp_path / "F")])
    assert exc.value.code == 2 and not (tmp_path / "F").exists()
