"""Shared fixtures: short virtual experiments built once per session."""

from dataclasses import replace

import numpy as np
import pytest

from pilotdyn.io.scenario import load_preset
from pilotdyn.simulation.run import run_scenario
from pilotdyn.studies.design import reference_postures



def short(name, duration=4.0, sample_rate=200.0, **kw):
    """A preset shortened for tests."""
    return load_preset(name).with_test(duration=duration, sample_rate=sample_rate, **kw)


def postures(name="table12-xyz", duration=6.0):
    """Four records of one arm at four collective positions (the preset's; the lever at 50 deg;
    the hinge 6 cm up; 6 cm aft), each with its own excitation seed (10 to 13):
    :func:`pilotdyn.studies.design.reference_postures` of the shortened preset."""
    return reference_postures(short(name, duration=duration))


@pytest.fixture(scope="session")
def table6_short():
    s = short("table6", duration=6.0)
    return s, run_scenario(s, progress=False)


@pytest.fixture(scope="session")
def table6_fine():
    """Gravity, all-axis excitation, 2 kHz output: for derivative and energy checks.

    At 2 kHz the Simpson quadrature of the powers is accurate to about 3e-7 of the kinetic
    energy (at 1 kHz, 5e-6): the energy check measures the model, not the quadrature.
    """
    s = short("table6", duration=2.0, sample_rate=2000.0, substeps=1)
    s = s.with_test(excitation=replace(s.test.excitation, axes="xyz"))
    return s, run_scenario(s, progress=False)


def mechanism_of(scenario):
    return scenario.model.build_mechanism()


def rng(seed=0):
    return np.random.default_rng(seed)
