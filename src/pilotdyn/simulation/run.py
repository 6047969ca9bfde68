"""A scenario's virtual test: the experiment simulated, then its measurement noise."""

from __future__ import annotations

import numpy as np

from .experiment import Experiment, simulate
from .measurement import apply_measurement_noise

__all__ = ["run_scenario", "record_memory", "available_memory", "check_record_memory"]

#: bytes per output sample a simulated record needs, measured on ``table6``
#: (``simulate`` of 10 s and 80 s: 21.5 MB more for 14 000 more samples, 1.6 kB, rounded up
#: for the noise draw, the file written and the reconstruction that reads it).
BYTES_PER_SAMPLE = 2500


def record_memory(duration: float, sample_rate: float) -> float:
    """Bytes of memory a simulated record of this length needs (an estimate, rounded up).

    Parameters
    ----------
    duration : float
        s, record length.
    sample_rate : float
        Hz, output sample rate.

    Returns
    -------
    float
        Bytes: :data:`BYTES_PER_SAMPLE` per output sample.
    """
    return BYTES_PER_SAMPLE * (float(duration) * float(sample_rate) + 1.0)


def available_memory() -> float | None:
    """Bytes of memory available to a new allocation (``MemAvailable`` of /proc/meminfo, else
    the physical memory), or None when the system does not say."""
    import os

    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_record_memory(scenario) -> None:
    """Refuse, before any work, a record too long for this machine's memory.

    Parameters
    ----------
    scenario : pilotdyn.io.scenario.Scenario
        Its test's ``duration`` (s) and ``sample_rate`` (Hz).

    Raises
    ------
    ScenarioError
        Naming the duration, the estimated size (:func:`record_memory`) and the memory
        available (:func:`available_memory`).
    """
    from ..errors import ScenarioError

    test = scenario.test
    need = record_memory(test.duration, test.sample_rate)
    have = available_memory()
    if have is not None and need > have:
        raise ScenarioError(f"{scenario.source}: duration {test.duration:g} s at {test.sample_rate:g} Hz "
                            f"needs about {need / 1e9:.3g} GB of memory, more than the {have / 1e9:.3g} GB "
                            f"available; shorten duration (at most about "
                            f"{have / BYTES_PER_SAMPLE / test.sample_rate:.3g} s here)")


def run_scenario(scenario, progress: bool | None = None, noise_level=None,
                 noise_seed: int | None = None) -> Experiment:
    """Build the scenario's mechanism, simulate its test and apply its measurement noise.

    Parameters
    ----------
    scenario : pilotdyn.io.scenario.Scenario
        Its ``model`` (body model) and ``test`` (vibration test).
    progress : bool, optional
        Show a progress bar (default: when standard error is a terminal).
    noise_level, noise_seed : optional
        Override the test's noise level and seed.

    Returns
    -------
    Experiment
        With its ``truth``; the scenario's text stored in it.
    """
    from dataclasses import replace

    from ..errors import PilotdynError

    check_record_memory(scenario)
    error = scenario.model_error
    try:
        # [model_error]: the simulation's body is the true one; the file keeps the nominal scenario
        mech = scenario.true_model.build_mechanism()
    except PilotdynError as exc:
        raise type(exc)(f"{scenario.source}: {exc}") from None
    test = scenario.test
    gravity = test.gravity if error is None else error.true_gravity(test.gravity)
    law, preload = test.law, "equilibrium"
    if test.cocontraction is not None:
        # the equilibrium preload plus the co-contraction's self-equilibrated part (issue 15)
        from ..model.dynamics import imposed_law

        law, preload = imposed_law(mech, test.law, gravity, test.cocontraction), "law"
    exp = simulate(mech, law, test.excitation, scenario.model.mounts,
                   duration=test.duration, sample_rate=test.sample_rate,
                   substeps=test.substeps, gravity=gravity, progress=progress,
                   scenario_text=scenario.text, preload=preload)
    if error is not None:
        truth = replace(exp.truth, model_error=error.record(scenario.model, scenario.true_model))
        exp = replace(exp, truth=truth, gravity=np.array(test.gravity, dtype=float))
    noise = test.noise
    level = noise.level if noise_level is None else noise_level
    seed = noise.seed if noise_seed is None else noise_seed
    return apply_measurement_noise(exp, level, seed, noise.cutoff, noise.channels)
