"""validate's report.html (report.html): the pole table's rows."""

import re

from pilotdyn.report.html import write_report


def _d(f, z):
    return {"frequency_hz": f, "damping_ratio": z}


def test_report_pole_rows_pair_near_equal_modes_by_pole(tmp_path):
    """Two modes 0.5 % apart whose estimates swap order when sorted by frequency
    (tests/test_model_linearization.py): each estimate is on the row of its own mode."""
    imposed = [_d(2.00, 0.30), _d(2.01, 0.05)]
    estimate = [_d(2.004, 0.051), _d(2.016, 0.29)]
    result = {"parameters": [], "law": "lvi", "method": "power-balance", "motion": "kinematic",
              "condition_number": 10.0, "residual_rms": 1e-9}
    validation = {"diverged": False, "fit_percent": 99.9, "inputs_note": "z",
                  "poles": {"identified": estimate + [_d(40.0, 0.9)]},
                  "linear_modes": {"imposed": imposed, "identified": estimate},
                  "subspace": {"identified": {"order": 6}}}
    write_report(tmp_path / "report.html", result, validation, [], "exp.h5")
    page = (tmp_path / "report.html").read_text()
    rows = [re.findall(r"<td>([^<]*)</td>", r) for r in re.findall(r"<tr><td class='l'>[^<]*</td>.*?</tr>", page)]
    assert rows[0] == ["2.016", "0.290", "2.000", "0.300", "2.016", "0.290"]
    assert rows[1] == ["2.004", "0.051", "2.010", "0.050", "2.004", "0.051"]
    assert rows[2] == ["40.000", "0.900", "–", "–", "–", "–"]
    assert len(rows) == 3
