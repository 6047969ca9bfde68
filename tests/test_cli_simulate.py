"""The simulate command: outputs, bad inputs (one-line error, non-zero exit, no file)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pilotdyn.cli import main
from pilotdyn.io.hdf5 import read_experiment

GOOD = """
name = "tiny"
duration = 1.0
sample_rate = 100.0
gravity = true
[subject]
sex = "female"
height = 1.65
mass = 60.0
[excitation]
axes = "xyz"
seed = 3
[law]
kind = "lvo"
wrist = { k = { x = 100.0, y = 50.0 }, r = { x = 3.0, y = 1.5 } }
elbow = { k = { z = 3.0 }, r = { z = 0.06 } }
shoulder = { k = { x = 15.0, y = 25.0, z = 35.0 }, r = { x = 0.15, y = 0.25, z = 0.35 } }
"""


def test_simulate_writes_the_spec_channels(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(GOOD)
    out = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(out)]) == 0
    exp = read_experiment(out)
    assert exp.time.shape == (101,)
    assert set(exp.imus) == {"upper_arm", "forearm"}
    assert exp.truth.law.kind == "lvo-bias"
    assert max(exp.truth.closure_violation) < 1e-9
    assert_allclose(exp.collective_angle, exp.truth.q[:, 7])
    assert_allclose(np.linalg.norm(exp.imus["forearm"].orientation, axis=1), 1.0, atol=1e-12)
    assert "closure violation" in capsys.readouterr().out


BAD = {
    "unknown key": (GOOD.replace("seed = 3", "seed = 3\nspeed = 2"), "excitation.speed"),
    "missing law": (GOOD[: GOOD.index("[law]")], "[law]"),
    "missing law kind": (GOOD.replace('kind = "lvo"\n', ""), "law.kind"),
    "unknown law": (GOOD.replace('kind = "lvo"', 'kind = "nonlinear"'), "law.kind"),
    "negative mass": (GOOD.replace("mass = 60.0", "mass = -60.0"), "subject.mass"),
    "NaN": (GOOD.replace("duration = 1.0", "duration = nan"), "duration"),
    "negative stiffness": (GOOD.replace("x = 15.0", "x = -15.0"), "law.shoulder.k"),
    "segment mass": (GOOD + "\n[subject.segments.forearm]\nmass = 0.0\n", "subject.segments.forearm.mass"),
    "unreachable": (GOOD + "\n[cockpit]\nshoulder = [0.12, 0.19, 1.55]\n", "cockpit.shoulder"),
    "bad toml": ("duration = = 3", "not valid TOML"),
    "bad axes": (GOOD.replace('axes = "xyz"', 'axes = "yx"'), "excitation.axes"),
    "wrong type": (GOOD.replace("gravity = true", 'gravity = "yes"'), "gravity"),
    "grip angle": (GOOD + "\n[arm]\ngrip_angle_deg = 120.0\n", "arm.grip_angle_deg"),
    "noise channels": (GOOD + '\n[noise]\nlevel = "low"\nchannels = "wrist"\n', "noise.channels"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_is_one_line_error_and_no_file(case, tmp_path, capsys):
    text, field = BAD[case]
    scen = tmp_path / "bad.toml"
    scen.write_text(text)
    out = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("pilotdyn: error:")
    assert field in err and "bad.toml" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [scen]  # no partial or temporary file


def test_missing_scenario_file_and_unknown_preset(tmp_path, capsys):
    out = tmp_path / "e.h5"
    assert main(["simulate", str(tmp_path / "none.toml"), "-o", str(out)]) == 2
    assert "none.toml" in capsys.readouterr().err
    assert main(["simulate", "--preset", "table99", "-o", str(out)]) == 2
    assert "table99" in capsys.readouterr().err
    assert not out.exists()


def test_corrupt_experiment_file_names_the_channel(tmp_path):
    import h5py

    from pilotdyn.errors import ExperimentFileError

    scen = tmp_path / "s.toml"
    scen.write_text(GOOD)
    out = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(out)]) == 0
    with h5py.File(out, "a") as f:
        f["imu/forearm/specific_force"][5, 1] = np.nan
    with pytest.raises(ExperimentFileError, match="imu/forearm/specific_force"):
        read_experiment(out)
    with h5py.File(out, "a") as f:
        del f["collective/angle"]
    with pytest.raises(ExperimentFileError, match="collective/angle"):
        read_experiment(out)


def test_unstable_explicit_substeps_is_refused(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(GOOD.replace("sample_rate = 100.0", "sample_rate = 20.0\nsubsteps = 1"))
    out = tmp_path / "e.h5"
    assert main(["simulate", str(scen), "-o", str(out)]) == 2
    assert "substeps = 1" in capsys.readouterr().err
    assert not out.exists()


def test_modes_command_prints_the_linearised_modes(capsys):
    from conftest import mechanism_of

    from pilotdyn.io.scenario import load_preset
    from pilotdyn.model.linearization import linearize

    assert main(["modes", "--preset", "table5"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[2:]]
    printed = np.array([[float(r[1]), float(r[2])] for r in rows])
    s = load_preset("table5")
    expected = np.array([[m.frequency_hz, m.damping_ratio] for m in linearize(mechanism_of(s), s.test.law, s.test.gravity).modes()])
    assert_allclose(printed, expected, atol=1e-3)
    assert main(["modes"]) == 2


def test_noisy_presets_are_table6_with_noise():
    from pilotdyn.io.scenario import load_preset
    from pilotdyn.model.dynamics import gravity_on

    base = load_preset("table6")
    for name, level in (("table14", "low"), ("table16", "high")):
        s = load_preset(name)
        assert s.test.noise.level == level and s.test.noise.seed == 0
        assert s.test.law.kind == base.test.law.kind and s.test.excitation == base.test.excitation
        assert_allclose(s.test.law.values, base.test.law.values)
        assert gravity_on(s.test.gravity) and s.test.duration == 30.0
