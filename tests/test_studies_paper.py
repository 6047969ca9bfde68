"""The numbers of ``pilotdyn paper`` (studies.paper): bounds, provenance, layout.

These tests check the identified values themselves, not only headings and keys: a ``paper``
that identified from the truth motion, or printed the imposed value as identified, fails them.
Records are shortened to 6 s (the paper's are 30 s), which keeps the noise-free errors
below 1e-4 % (measured 2026-12-15: largest 7.8e-5 %, table12 Z exc.).
"""

import json
import re
from dataclasses import replace

import numpy as np
import pytest

from pilotdyn.cli import main
from pilotdyn.io.scenario import load_preset
from pilotdyn.simulation.measurement import apply_measurement_noise
from pilotdyn.simulation.run import run_scenario
from pilotdyn.studies.paper import format_table, run_case

DURATION = 6.0


@pytest.fixture(scope="module")
def table5_record():
    s = load_preset("table5").with_test(duration=DURATION)
    return run_scenario(s, progress=False)


def _values(case):
    return np.array([p["value"] for p in case.columns[0][2]["parameters"]])


def _kr_errors(entry):
    return np.array([p["error_percent"] for p in entry["parameters"] if p["name"] != "m0"])


def test_paper_json_numbers_within_bounds(tmp_path, capsys):
    """``paper --json``: every k and r of the noise-free Table 12 (Z and XYZ excitation)
    within 1e-3 % of the imposed law, each value consistent with its error, each m0 at the
    equilibrium preload, the collective mode's N4SID pole at the linearised mechanism's."""
    out = tmp_path / "t12.json"
    assert main(["paper", "--case", "table12", "--duration", str(DURATION), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())["table12"]
    assert [c["label"] for c in doc["columns"]] == ["Z exc.", "XYZ exc."]
    for col in doc["columns"]:
        res = col["result"]
        assert res["motion"] == "kinematic" and res["law"] == "lvo-bias"
        for p in res["parameters"]:
            if p["name"] == "m0":
                assert p["value"] == pytest.approx(p["imposed"], rel=1e-4, abs=1e-6), p
                continue
            assert abs(p["error_percent"]) < 1e-3, p
            assert p["value"] == pytest.approx(p["imposed"] * (1 + p["error_percent"] / 100), rel=1e-12)
        err = _kr_errors(res)
        assert np.all(err != 0.0)            # an estimate, not the imposed value copied
        val = res["validation"]
        assert not val["diverged"] and val["fit_percent"] > 99.9
        # the collective mode: the N4SID pole of the re-simulation at the linearised mechanism's
        lin = val["linear_modes"]["imposed"][0]
        ident = min(val["poles"]["identified"], key=lambda q: abs(q["frequency_hz"] - lin["frequency_hz"]))
        assert ident["frequency_hz"] == pytest.approx(lin["frequency_hz"], rel=0.01)
        assert ident["damping_ratio"] == pytest.approx(lin["damping_ratio"], abs=0.01)
        assert ident["stable_across_orders"] and not ident["unstable"]


def test_identified_values_come_from_the_measured_channels(table5_record):
    """A measured channel altered moves the estimates; the truth motion altered does not."""
    exp = table5_record
    base = run_case("table5", duration=DURATION, validate_results=False, experiments={"table5": exp})
    # the collective's angle sensor reading 2 % high: the identified k and r move by percents
    scaled = replace(exp, collective_angle=1.02 * exp.collective_angle)
    moved = run_case("table5", duration=DURATION, validate_results=False, experiments={"table5": scaled})
    rel = np.abs(_values(moved) / _values(base) - 1.0)
    assert rel.max() > 0.1 and np.count_nonzero(rel > 1e-3) >= 4, rel
    # the truth's joint motion zeroed: the identification never reads it, nothing changes
    t = exp.truth
    blind = replace(exp, truth=replace(t, q=np.zeros_like(t.q), v=np.zeros_like(t.v), a=np.zeros_like(t.a)))
    same = run_case("table5", duration=DURATION, validate_results=False, experiments={"table5": blind})
    np.testing.assert_array_equal(_values(same), _values(base))


def test_noisy_estimate_is_not_the_imposed_value(table5_record):
    """With a small noise (epsilon 1e-3 on the arm sensors' poses) every k and r is off by a
    nonzero amount within 5 % (measured: 0.002 to 2.8 %)."""
    noisy = apply_measurement_noise(table5_record, 1e-3, 3, channels="arm-pose")
    case = run_case("table5", duration=DURATION, validate_results=False, experiments={"table5": noisy})
    err = np.abs(_kr_errors(case.columns[0][2]))
    assert np.all(err > 1e-4) and np.all(err < 5.0), err


def test_tables_are_fixed_width_with_spaced_signed_errors(table5_record):
    case = run_case("table5", duration=DURATION, validate_results=False,
                    experiments={"table5": table5_record})
    lines = format_table(case).splitlines()
    header, rule = lines[1], lines[2]
    assert set(rule) == {"-"}
    assert "imposed  identified" in header and "  error %" in header
    body = lines[3:9]                      # wrist, elbow, shoulder: k and r
    col = header.index("param.")
    assert [ln[col:col + 6].strip() for ln in body] == ["k", "r"] * 3
    assert lines[9].startswith("  identified: preset table5")
    end_imposed = header.index("imposed") + len("imposed")
    end_value = header.index("identified") + len("identified")
    end_error = header.index("error %") + len("error %")
    for ln in body:
        # every number ends under its header, and an error is signed and spaced off its value
        assert ln[end_imposed - 1] != " " and ln[end_value - 1] != " " and ln[end_error - 1] != " ", ln
        assert re.search(r"\d  +[+-]\d", ln), ln


def test_pole_table_puts_near_equal_modes_on_their_rows_whatever_their_order():
    """Two modes 0.5 % apart in frequency whose estimates swap order when sorted (as in
    tests/test_model_linearization.py): each estimate goes on its own mode's row, and the
    identified law's linearised modes too; a spurious pole gets a row of its own."""
    from pilotdyn.studies.paper import pole_table

    def d(f, z):
        return {"frequency_hz": f, "damping_ratio": z}

    imposed = [d(2.00, 0.30), d(2.01, 0.05)]
    estimate = [d(2.004, 0.051), d(2.016, 0.29)]            # sorted by frequency: swapped
    lines = pole_table([("N4SID identified", estimate + [d(40.0, 0.9)])],
                       [("lin. imposed", imposed), ("lin. identified", estimate)])
    rows = [ln.split() for ln in lines[3:]]
    assert rows[0] == ["1", "mode", "2.016", "0.290", "2.000", "0.300", "2.016", "0.290"]
    assert rows[1] == ["2", "mode", "2.004", "0.051", "2.010", "0.050", "2.004", "0.051"]
    assert rows[2] == ["3", "(no", "mode)", "40.000", "0.900"]
    assert len(rows) == 3
