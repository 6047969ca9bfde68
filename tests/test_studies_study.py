"""pilotdyn study / study-report: study files, cases, Dask runs that survive interruptions."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pilotdyn.cli import main
from pilotdyn.report.study import Z95, summarise_study
from pilotdyn.studies.study import parse_study, read_results, run_case, study_cases

SRC = Path(__file__).resolve().parents[1] / "src"

BASE = """
base = "table6"
law = "lvi-bias"
seeds = 2
motion = ["direct", "kinematic"]
[set]
duration = 3.0
[grid]
"noise.level" = ["low", "high"]
"""


def test_cases_are_the_product_of_grid_draws_seeds_and_options():
    text = BASE + """
"subject.height" = [1.6, 1.9]
[draws]
count = 3
seed = 7
"subject.sex" = { choice = ["male", "female"] }
"subject.mass" = { percentile = [5, 95], mean = { male = 80.0, female = 65.0 }, sd = 10.0 }
"""
    study = parse_study(text, "s.toml")
    rows = study_cases(study)
    assert len(rows) == 2 * 2 * 3 * 2 * 2
    assert len({r["case_id"] for r in rows}) == len(rows)
    # content-addressed: the same study gives the same ids; another seed list other ones
    assert [r["case_id"] for r in study_cases(parse_study(text, "other-name.toml"))] == [r["case_id"] for r in rows]
    # the drawn subjects are the same at every grid point (common random numbers) and the
    # mass is the percentile of the drawn sex's normal population
    from scipy.stats import norm
    by_draw = {}
    for r in rows:
        v = r["values"]
        mean = 80.0 if v["subject.sex"] == "male" else 65.0
        assert v["subject.mass"] == pytest.approx(mean + 10.0 * norm.ppf(v["subject.mass.percentile"] / 100))
        assert 5 <= v["subject.mass.percentile"] <= 95
        by_draw.setdefault(r["draw"], set()).add((v["subject.sex"], v["subject.mass"]))
        assert f"height = {v['subject.height']}" in r["scenario"]
    assert all(len(s) == 1 for s in by_draw.values())


@pytest.mark.parametrize("text, match", [
    ("base = 'table6'\nlaw = 'lvi-bias'\nsedes = 3\n", "unknown field 'sedes' \\(known: name, description, base"),
    ("base = 'table66'\nlaw = 'lvi-bias'\n", "base 'table66' is neither a preset"),
    ("base = 'table6'\nlaw = 'lvx'\n", "law must be one of"),
    ("base = 'table6'\nlaw = 'lvi'\n[grid]\n'subject.heigth' = [1.7]\n", "unknown field 'subject.heigth'"),
    ("base = 'table6'\nlaw = 'lvi'\n[grid]\n'subject.height' = [1.7, 2.5]\n", "point subject.height = 2.5: .*height"),
    ("base = 'table6'\nlaw = 'lvi'\n[grid]\n'noise.level' = 'high'\n", "grid.noise.level must be a non-empty list"),
    ("base = 'table6'\nlaw = 'lvi'\nmotion = ['kinematic', 'magic']\n", "motion must be one of"),
    ("base = 'table6'\nlaw = 'lvi'\n[draws]\ncount = 2\n'subject.mass' = { uniform = [90, 60] }\n",
     "draws.subject.mass.uniform must be"),
    ("base = 'table6'\nlaw = 'lvi'\n[draws]\n'subject.mass' = { uniform = [60, 90] }\n", "draws.count"),
    ("base = 'table6'\nlaw = 'lvi'\n[draws]\ncount = 2\n'subject.height' = { percentile = [5, 95], mean = 1.7 }\n",
     "needs the population's sd"),
    ("base = 'table6'\nlaw = 'lvi'\n[set]\nduration = 3.0\n[grid]\nduration = [2.0]\n", "in both"),
])
def test_bad_study_files_give_one_line_naming_the_key(tmp_path, capsys, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "r.parquet"
    assert main(["study", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pilotdyn: error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err
    import re
    assert re.search(match, err), err
    assert not out.exists() and not (tmp_path / "r.parquet.parts").exists()


def test_run_case_exact_and_failed_rows():
    text = """
base = "table6"
law = "lvi-bias"
seeds = 1
motion = ["truth", "kinematic", "kinematic+rates"]
rate_crossover_hz = 30.0
[set]
duration = 3.0
[grid]
sample_rate = [200.0, 50.0]
"""
    rows = study_cases(parse_study(text, "s.toml"))
    out = {(r["values"]["sample_rate"], r["motion"]): run_case(r) for r in rows}
    for motion in ("truth", "kinematic"):
        o = out[(200.0, motion)]
        assert o["status"] == "ok" and o["reason"] == ""
        for p in ("wrist.k", "wrist.r", "elbow.k", "shoulder.r"):
            assert abs(o[f"{p}.error_percent"]) < 1e-5            # noise-free: exact to round-off
            assert o[f"{p}.imposed"] == pytest.approx(o[p], rel=1e-7)
        assert o["route"] == {"truth": "truth", "kinematic": "ID+KIN"}[motion]
    # 30 Hz is above the Nyquist frequency of 50 Hz records: the case fails, with its reason
    bad = out[(50.0, "kinematic+rates")]
    assert bad["status"] == "failed" and "crossover" in bad["reason"] and "\n" not in bad["reason"]
    assert "wrist.k" not in bad and bad["wall_time"] > 0


def test_coverage_of_calibrated_and_overconfident_intervals():
    rng = np.random.default_rng(3)
    n = 4000
    se = np.full(n, 2.0)
    rows = {"case_id": [f"c{i}" for i in range(n)], "case": range(n), "status": "ok", "reason": "", "route": "ID+KIN",
            "noise.level": np.where(np.arange(n) < n // 2, "low", "high"), "wall_time": 0.1}
    df = pd.DataFrame(rows)
    value = 10.0 + se * rng.standard_normal(n)
    for name, stderr in (("a.k", se), ("a.r", se / 2)):     # a.r claims half its real spread
        df[name] = value
        df[f"{name}.stderr"] = stderr
        df[f"{name}.imposed"] = 10.0
        df[f"{name}.error_percent"] = 100 * (value - 10.0) / 10.0
        df[f"{name}.flags"] = ""
    summary = summarise_study(df, ["noise.level"])
    assert [g["label"] for g in summary["groups"]] == ["noise.level=low", "noise.level=high"]
    cov = {r["parameter"]: r for r in summary["coverage"][0]["parameters"]}
    assert cov["a.k"]["coverage"] == pytest.approx(0.95, abs=3 * cov["a.k"]["coverage_se"])
    # intervals half as wide cover P(|z| < 0.98) = 0.673
    from scipy.stats import norm
    assert cov["a.r"]["coverage"] == pytest.approx(2 * norm.cdf(Z95 / 2) - 1, abs=0.03)
    assert cov["a.k"]["error_std"] == pytest.approx(20.0, rel=0.05)


def _study_process(study, out, *extra):
    env = dict(os.environ, PYTHONPATH=str(SRC), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-c", "import sys; from pilotdyn.cli import main; "
                             "sys.exit(main(sys.argv[1:]))", "study", str(study), "-o", str(out), *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _children(pid):
    import psutil
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.slow
def test_interrupted_and_killed_worker_study_ends_with_every_case_once(tmp_path):
    study = tmp_path / "study.toml"
    # 2 levels x 6 seeds x 2 motions x 6 excitations = 144 cases of 3 s, each excitation its own
    # simulation: enough work that the study is still running when its first part file appears
    # (on an idle machine 24 cases sharing two simulations finished before the signal landed)
    study.write_text(BASE.replace("seeds = 2", "seeds = 6") + '"excitation.seed" = [1, 2, 3, 4, 5, 6]\n')
    out = tmp_path / "RESULTS.parquet"
    parts = tmp_path / "RESULTS.parquet.parts"
    n = 144
    # 1. SIGTERM once the first rows are on disk: exit 143, the finished cases kept
    proc = _study_process(study, out, "--workers", "2")
    deadline = time.time() + 240
    while not list(parts.glob("part-*.parquet")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated by signal SIGTERM" in err and "rerun the same command" in err and "Traceback" not in err
    first = read_results(out)
    assert 0 < len(first) < n and first["case_id"].is_unique and (first["status"] == "ok").all()
    # 2. rerun; a worker killed while it computes: Dask reruns its case elsewhere
    proc = _study_process(study, out, "--workers", "2")
    killed = None
    deadline = time.time() + 240
    while killed is None and proc.poll() is None and time.time() < deadline:
        busy = [c for c in _children(proc.pid) if c.cpu_times().user > 2.0 and "python" in c.name()]
        if busy and list(parts.glob("part-*.parquet")):
            killed = busy[0].pid
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.1)
    stdout, err = proc.communicate(timeout=300)
    assert killed is not None, "the study ended before a worker could be killed"
    assert proc.returncode == 0, err
    assert f"({len(first)} already in" in stdout
    final = read_results(out)
    assert len(final) == n and final["case_id"].is_unique and (final["status"] == "ok").all()
    assert sorted(final["case"]) == list(range(n))
    assert not parts.exists()
    assert not final["worker"].str.endswith(f":{killed}").all()
    # 3. a third run has nothing to do and leaves the file as it is
    stamp = out.stat().st_mtime_ns
    assert main(["study", str(study), "-o", str(out)]) == 0
    assert out.stat().st_mtime_ns == stamp
    # 4. the report
    rep = tmp_path / "report"
    assert main(["study-report", str(out), "-o", str(rep)]) == 0
    for f in ("report.html", "errors.png", "coverage.png", "summary.json", "table.txt"):
        assert (rep / f).stat().st_size > 0
    html = (rep / "report.html").read_text()
    assert "noise.level=high, excitation.seed=1, route=ID+KIN" in html and "coverage" in html
    # 5. another study does not write into these results
    other = tmp_path / "other.toml"
    other.write_text(BASE.replace("duration = 3.0", "duration = 4.0"))
    assert main(["study", str(other), "-o", str(out)]) == 2
    assert out.stat().st_mtime_ns == stamp


def test_gravity_of_the_truth_does_not_change_the_estimate(monkeypatch):
    """A case identifies with the record's own gravity; the truth's (zeroed here) is never used."""
    from dataclasses import replace

    import numpy as np

    import pilotdyn.simulation.run as simulation_run
    from pilotdyn.studies import study

    text = 'base = "table6"\nlaw = "lvi-bias"\nseeds = 1\nmotion = ["direct"]\n[set]\nduration = 2.0\n'
    row = study_cases(parse_study(text, "s.toml"))[0]
    monkeypatch.setattr(study, "_CACHE", {})
    a = run_case(row)
    original = simulation_run.simulate

    calls = []

    def without_truth_gravity(*args, **kw):
        calls.append(1)
        exp = original(*args, **kw)
        return replace(exp, truth=replace(exp.truth, gravity=np.zeros(3)))

    monkeypatch.setattr(simulation_run, "simulate", without_truth_gravity)
    monkeypatch.setattr(study, "_CACHE", {})
    b = run_case(row)
    assert calls and a["status"] == b["status"] == "ok"
    estimates = [k for k in a if k.rsplit(".", 1)[-1] in ("k", "r") or "m0" in k]
    assert "wrist.k" in estimates and any("m0" in k for k in estimates)
    assert {k: b[k] for k in estimates} == {k: a[k] for k in estimates}


def test_cases_of_one_simulation_share_it_and_batch_into_tasks(monkeypatch):
    """Seeds, routes and noise levels of one point: one simulation, one placement; the tasks group
    by simulation and each batched row equals the row of the case run alone."""
    import pilotdyn.simulation.run as simulation_run
    from pilotdyn.model.body import BodyModel
    from pilotdyn.studies import study

    text = BASE.replace("[grid]", '[grid]\n"subject.height" = [1.7, 1.8]')
    rows = study_cases(parse_study(text, "s.toml"))
    assert len(rows) == 2 * 2 * 2 * 2                         # levels x heights x seeds x motions
    assert len({study.simulation_key(r["scenario"]) for r in rows}) == 2      # one per height
    tasks = study._tasks(rows, 3)
    assert [len(t) for t in tasks] == [3, 3, 2, 3, 3, 2]
    assert all(len({study.simulation_key(r["scenario"]) for r in t}) == 1 for t in tasks)
    assert sorted(r["case"] for t in tasks for r in t) == list(range(16))
    sims, placements = [], []
    original_sim, original_build = simulation_run.simulate, BodyModel.build_mechanism
    monkeypatch.setattr(simulation_run, "simulate", lambda *a, **k: sims.append(1) or original_sim(*a, **k))
    monkeypatch.setattr(BodyModel, "build_mechanism", lambda self, *a, **k: placements.append(1)
                        or original_build(self, *a, **k))
    monkeypatch.setattr(study, "_CACHE", {})
    point = [r for r in rows if r["values"]["subject.height"] == 1.7]
    batched = study.run_cases(point)
    assert len(sims) == 1 and len(placements) == 2            # the simulation's body and the nominal one
    assert [b["case_id"] for b in batched] == [r["case_id"] for r in point]
    monkeypatch.setattr(study, "_CACHE", {})
    for row, b in zip(point[::3], batched[::3]):
        alone = run_case(row)
        assert b["status"] == alone["status"] == "ok"
        assert {k: v for k, v in b.items() if k not in ("wall_time", "cpu_time")} == \
            {k: v for k, v in alone.items() if k not in ("wall_time", "cpu_time")}


def test_a_case_simulates_the_true_body_of_its_model_error():
    """[model_error] in a study: the record is made on the true body, identified on the nominal one."""
    text = BASE.replace('[grid]\n"noise.level" = ["low", "high"]', '[grid]\n"model_error.forearm.mass" = [1.0, 0.7]')
    text = text.replace('motion = ["direct", "kinematic"]', 'motion = ["truth"]').replace("seeds = 2", "seeds = 1")
    rows = study_cases(parse_study(text, "s.toml"))
    nominal, wrong = (run_case(r) for r in rows)
    assert nominal["status"] == wrong["status"] == "ok"
    assert abs(nominal["wrist.k.error_percent"]) < 1e-5      # same body: exact to round-off
    # a forearm 30 % lighter than the model: the estimates absorb the wrong inertia (main before
    # this test ignored [model_error] in studies: 0 % errors, an inverse crime)
    assert max(abs(wrong[f"{j}.error_percent"]) for j in ("wrist.k", "elbow.k", "shoulder.k")) > 1.0


def test_a_case_identifies_one_law_from_several_records(tmp_path, capsys):
    """[[records]]: each case simulates the postures, identifies the shared k, r by the impedance
    stack (as identify A.h5 B.h5 ...); four postures determine the orthotropic law that one
    posture cannot (tests/test_estimation_records.py, the same postures)."""
    from pilotdyn.io.scenario import load_preset

    h = np.asarray(load_preset("table12-xyz").model.cockpit.collective.hinge, dtype=float)
    up, aft = (h + [0, 0, 0.06]).tolist(), (h + [-0.06, 0, 0]).tolist()
    text = f"""
base = "table12-xyz"
law = "lvo-bias"
seeds = 1
motion = ["truth"]
[set]
duration = 6.0
[[records]]
"excitation.seed" = 10
[[records]]
"excitation.seed" = 11
"cockpit.collective.elevation_deg" = 50.0
[[records]]
"excitation.seed" = 12
"cockpit.collective.hinge" = {up}
[[records]]
"excitation.seed" = 13
"cockpit.collective.hinge" = {aft}
"""
    rows = study_cases(parse_study(text, "s.toml"))
    assert len(rows) == 1 and len(rows[0]["records"]) == 4
    out = run_case(rows[0])
    assert out["status"] == "ok", out["reason"]
    assert out["records"] == 4 and np.isfinite(out["reduced_chi2"])
    errors = {k: v for k, v in out.items() if k.endswith(".error_percent") and v is not None}
    assert len(errors) == 12 and not any(".m0" in k for k in errors)       # k, r shared; preloads per record
    assert max(abs(v) for v in errors.values()) < 3.0, errors
    one = run_case(study_cases(parse_study(text.split("[[records]]")[0] + "[[records]]\n\"excitation.seed\" = 10\n",
                                           "s.toml"))[0])
    assert one["status"] == "ok" and "undetermined_combination" in " ".join(
        str(v) for k, v in one.items() if k.endswith(".flags"))
    # the ids of a study without records do not change; a bad records table is refused before any case
    assert rows[0]["case_id"] != study_cases(parse_study(text.split("[[records]]")[0], "s.toml"))[0]["case_id"]
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('law = "lvo-bias"', 'law = "lvo-bias"\npreload = "free"'))
    assert main(["study", str(bad), "-o", str(tmp_path / "r.parquet")]) == 2
    err = capsys.readouterr().err
    assert "records" in err and "preload" in err and "Traceback" not in err
