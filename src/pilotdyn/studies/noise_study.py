"""The paper's noisy study (Section 4.4, Tables 14 and 16) with statistics over noise seeds.

Case ``table14`` (noise ``low``) and ``table16`` (noise ``high``): preset ``table6`` (LVI law
of Table 4 with the equilibrium preload, gravity, heave only) simulated once; for each seed
``apply_measurement_noise(exact, level, seed)`` puts noise on every measured channel, and
law ``lvi-bias`` is identified twice:

* **ID**: the ``direct`` motion (:func:`pilotdyn.estimation.direct.direct_motion`);
* **ID+KIN**: the over-constrained kinematic inversion (:func:`pilotdyn.estimation.reconstruction.reconstruct`)
  with the weights ``K_c`` of :func:`noise_weights` (inverse variance of each group's applied
  noise).

Seeds run in parallel (:class:`concurrent.futures.ProcessPoolExecutor`, one worker per core).
The result holds, per parameter, the mean and standard deviation over seeds of the error %,
the mean standard error and the flags; :func:`format_noise_table` prints it in the layout of
Tables 14/16. Estimators (``preload``):

* ``"equilibrium"`` (default): :func:`identify_equilibrium_preload`, the power balance with the
  preload restricted to the combinations that load the mechanism's degrees of freedom;
* ``"free"``: :func:`pilotdyn.estimation.identification.identify_power_balance` as ``pilotdyn identify``.

Why, and the figures: ``docs/noise-study.md``.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from ..errors import PilotdynError
from ..estimation.direct import direct_motion
from ..estimation.identification import (
    FLAG_ABBREVIATIONS,
    identify_equilibrium_preload,
    identify_power_balance,
)
from ..estimation.weights import noise_weights
from ..estimation.reconstruction import (
    ReconstructionWeights,
    integrate_rates,
    reconstruct,
)
from ..io.scenario import load_preset, scenario_gravity
from ..model.mechanism import Mechanism
from ..report.text import cell_number, cell_signed, text_table
from ..simulation.experiment import Experiment
from ..simulation.measurement import apply_measurement_noise
from ..simulation.noise import resolve_noise_level
from ..simulation.run import run_scenario

__all__ = ["NOISE_CASES", "NoiseStudyResult", "run_noise_case", "run_noise_study", "noise_weights",
           "identify_equilibrium_preload", "format_noise_table", "BOUNDS"]

#: Hz, crossover of the rate integration in the cases whose gyroscopes are exact: below the
#: 0.2 Hz of the excitation (docs/noise-study.md, "Rate integration").
RATE_CROSSOVER_HZ = 0.05
# case -> (title, noise level, noisy channels, preset, rate-integration crossover or None). The paper's Section 4.4 puts the noise on
# the arm sensors' positions and orientations only ("arm-pose"); the "-all" cases put it on
# every measured channel, accelerometers, gyroscopes, seat and collective included (``docs/noise.md``).
NOISE_CASES = {
    "table14": ("Table 14: LVI law with bias, gravity, heave only, noise low on the arm sensors' "
                "positions and orientations", "low", "arm-pose", "table14", RATE_CROSSOVER_HZ),
    "table16": ("Table 16: LVI law with bias, gravity, heave only, noise high on the arm sensors' "
                "positions and orientations", "high", "arm-pose", "table16", RATE_CROSSOVER_HZ),
    "table14-all": ("Table 14, noise low on every channel", "low", "all", "table14", None),
    "table16-all": ("Table 16, noise high on every channel", "high", "all", "table16", None),
}
#: Accuracy targets of the issue: |mean error %| of every k and r, per level.
BOUNDS = {"low": 10.0, "high": 25.0}
PRESET = "table6"
LAW = "lvi-bias"
#: The optional third route: ID+KIN with the coordinates from the integrated rates
#: (:func:`pilotdyn.estimation.reconstruction.integrate_rates`), for records whose gyroscopes are far
#: more accurate than their pose measurements.
RATE_ROUTE = "ID+KIN+RI"


# --------------------------------------------------------------------------- weights


# --------------------------------------------------------------------------- estimator


_ESTIMATORS = {"equilibrium": identify_equilibrium_preload, "free": identify_power_balance}


# --------------------------------------------------------------------------- one seed

_WORKER: dict = {}


def _init_worker(mechanism, experiment, level, law, preload, weights, channels="all", rate_crossover_hz=None):
    _WORKER.update(mechanism=mechanism, experiment=experiment, level=level, law=law,
                   preload=preload, weights=weights, channels=channels, rate_crossover_hz=rate_crossover_hz)


def identify_noisy(mechanism: Mechanism, experiment: Experiment, level, seed: int, law: str = LAW,
                   preload: str = "equilibrium", weights: str = "inverse-variance",
                   channels="all", rate_crossover_hz: float | None = None) -> dict:
    """One noise draw: noisy channels, then ID and ID+KIN.

    Parameters
    ----------
    mechanism : Mechanism
    experiment : Experiment
        The exact (noise-free) simulated experiment, with its truth.
    level : str or float
        Noise level or ε.
    seed : int
        Noise seed (``apply_measurement_noise``).
    law : str
    preload : {'equilibrium', 'free'}
        Estimator (module docstring).
    weights : {'inverse-variance', 'equal'}
        ``K_c`` of ID+KIN: :func:`noise_weights`, or 1 for every group (and the default joint
        spring).
    channels : {'all', 'arm-pose'} or iterable of str
        The noisy channels (:func:`pilotdyn.simulation.experiment.noise_channel_names`).
    rate_crossover_hz : float, optional
        Hz; when given, a third route ``ID+KIN+RI``: the ID+KIN motion through
        :func:`pilotdyn.estimation.reconstruction.integrate_rates`.

    Returns
    -------
    dict
        ``{"seed": seed, "ID": RESULT dict, "ID+KIN": RESULT dict}`` (and ``"ID+KIN+RI"``) (``Identification.to_dict``
        against the imposed law).
    """
    if preload not in _ESTIMATORS:
        raise PilotdynError(f"preload must be one of {', '.join(_ESTIMATORS)}, got {preload!r}")
    estimate = _ESTIMATORS[preload]
    g = scenario_gravity(experiment.scenario, "noise study (scenario attribute)")  # never the truth's
    noisy = apply_measurement_noise(experiment, level, seed, channels=channels)
    if weights == "inverse-variance":
        w = noise_weights(noisy, level)
    elif weights == "equal":
        w = ReconstructionWeights(position=1.0, orientation=1.0, collective=1.0)
    else:
        raise PilotdynError(f"weights must be 'inverse-variance' or 'equal', got {weights!r}")
    out = {"seed": int(seed)}
    out["ID"] = estimate(mechanism, direct_motion(mechanism, noisy), law, g).to_dict(experiment.truth.law)
    kin = reconstruct(mechanism, noisy, weights=w, gravity=g, progress=False)
    out["ID+KIN"] = estimate(mechanism, kin, law, g).to_dict(experiment.truth.law)
    if rate_crossover_hz is not None:
        out[RATE_ROUTE] = estimate(mechanism, integrate_rates(mechanism, kin, rate_crossover_hz), law,
                                   g).to_dict(experiment.truth.law)
    return out


def _run_seed(seed):
    w = _WORKER
    return identify_noisy(w["mechanism"], w["experiment"], w["level"], seed, w["law"], w["preload"],
                          w["weights"], w["channels"], w["rate_crossover_hz"])


# --------------------------------------------------------------------------- study


@dataclass(frozen=True)
class NoiseStudyResult:
    """Statistics of a noisy study over seeds.

    Attributes
    ----------
    name, title : str
    level : str or float
    epsilon : float
    seeds : tuple of int
    duration : float
        s, of the simulated record.
    preload, weights : str
        Estimator and ``K_c`` choice.
    rows : tuple of dict
        Per parameter: ``joint``, ``coordinate``, ``name``, ``unit``, ``imposed`` and, per route
        (``"ID"``, ``"ID+KIN"``), a dict with ``value_mean``, ``error_mean``, ``error_std``
        (error % over seeds, ``None`` for preloads), ``abs_error_mean``, ``stderr_mean``
        (mean standard error, same unit), ``stderr_percent`` (its % of the imposed value),
        ``flags`` (union over seeds, with the count of seeds that raised each) and
        ``missed`` (for k and r: the bound of the level exceeded by ``|error_mean|``; True,
        False or None when the level has no bound).
    per_seed : tuple of dict
        The results of :func:`identify_noisy`.
    channels : str
        The noisy channels: ``all``, ``arm-pose`` or a comma-separated list.
    rate_crossover_hz : float or None
        Hz, crossover of the route ``ID+KIN+RI``; None when it was not run.

    The mean power the dampings dissipate along the record
    (:attr:`pilotdyn.estimation.identification.Identification.damping_power`), a combination the
    heave-only record determines far better than the correlated dampings themselves, is
    summarised per route by :meth:`damping_power`.
    """

    name: str
    title: str
    level: object
    epsilon: float
    seeds: tuple
    duration: float
    preload: str
    weights: str
    rows: tuple
    per_seed: tuple
    channels: str = "all"
    rate_crossover_hz: float | None = None

    @property
    def routes(self) -> tuple:
        """The routes of the study: ``ID``, ``ID+KIN`` and, if run, ``ID+KIN+RI``."""
        return _routes(self.per_seed)

    def largest_error(self, route: str) -> float:
        """Largest ``|mean error %|`` over the k and r of a route."""
        return max(abs(r[route]["error_mean"]) for r in self.rows if r["name"] != "m0")

    def damping_power(self, route: str) -> dict:
        """Error % over seeds of the dampings' dissipated power: ``error_mean``, ``error_std``
        and ``stderr_percent`` (mean standard error in % of the imposed value)."""
        entries = [s[route]["damping_power"] for s in self.per_seed]
        e = np.array([d["error_percent"] for d in entries], dtype=float)
        se = np.array([100.0 * d["stderr"] / abs(d["imposed"]) for d in entries])
        return {"error_mean": float(e.mean()), "error_std": float(e.std(ddof=1)) if e.size > 1 else 0.0,
                "stderr_percent": float(se.mean())}

    def to_dict(self) -> dict:
        """Plain types, for ``--json``."""
        return {"case": self.name, "title": self.title, "level": self.level, "epsilon": self.epsilon,
                "seeds": list(self.seeds), "duration": self.duration, "preload": self.preload,
                "weights": self.weights, "channels": self.channels,
                "rate_crossover_hz": self.rate_crossover_hz, "bound_percent": BOUNDS.get(self.level),
                "largest_error_percent": {r: self.largest_error(r) for r in self.routes},
                "damping_power_error_percent": {r: self.damping_power(r) for r in self.routes},
                "parameters": list(self.rows), "per_seed": list(self.per_seed)}


def _routes(per_seed) -> tuple:
    return tuple(k for k in per_seed[0] if k != "seed")


def _statistics(per_seed, level) -> tuple:
    bound = BOUNDS.get(level)
    first = per_seed[0]["ID"]["parameters"]
    rows = []
    for i, p in enumerate(first):
        row = {k: p[k] for k in ("joint", "coordinate", "name", "unit")}
        row["imposed"] = p.get("imposed")
        for route in _routes(per_seed):
            entries = [s[route]["parameters"][i] for s in per_seed]
            values = np.array([e["value"] for e in entries])
            stderr = np.array([e["stderr"] for e in entries])
            errs = [e.get("error_percent") for e in entries]
            stat = {"value_mean": float(values.mean()), "value_std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
                    "stderr_mean": float(stderr.mean())}
            if p["name"] != "m0" and all(e is not None for e in errs):
                e = np.array(errs, dtype=float)
                stat.update(error_mean=float(e.mean()), error_std=float(e.std(ddof=1)) if len(e) > 1 else 0.0,
                            abs_error_mean=float(np.abs(e).mean()),
                            stderr_percent=float(100.0 * stderr.mean() / abs(row["imposed"])))
                stat["missed"] = None if bound is None else bool(abs(stat["error_mean"]) > bound)
            else:
                stat.update(error_mean=None, error_std=None, abs_error_mean=None, stderr_percent=None,
                            missed=None)
            counts = {}
            for e in entries:
                for f in e["flags"]:
                    counts[f] = counts.get(f, 0) + 1
            stat["flags"] = counts
            row[route] = stat
        rows.append(row)
    return tuple(rows)


def run_noise_study(level, seeds=20, duration: float | None = None, preload: str = "equilibrium",
                    weights: str = "inverse-variance", workers: int | None = None,
                    name: str = "custom", title: str | None = None, law: str = LAW,
                    preset=PRESET, progress=None, channels="all",
                    rate_crossover_hz: float | None = None) -> NoiseStudyResult:
    """Simulate ``preset`` once, then ID and ID+KIN on ``seeds`` noise draws in parallel.

    Parameters
    ----------
    level : str or float
        Noise level (``low``, ``high``) or ε.
    seeds : int or sequence of int
        Number of seeds (0, 1, ..., seeds - 1) or the seeds themselves.
    duration : float, optional
        s; default the preset's (30 s).
    preload : {'equilibrium', 'free'}
    weights : {'inverse-variance', 'equal'}
    workers : int, optional
        Processes; default ``os.cpu_count()`` (1 runs in this process).
    name, title : str
    law : str
        The law identified (default ``lvi-bias``).
    preset : str or Scenario
        A built-in preset's name or a parsed scenario (its noise settings are ignored: the
        exact record is simulated once, the noise drawn per seed).
    progress : bool, optional
        Progress bar on standard error (default: when it is a terminal).
    channels : {'all', 'arm-pose'} or iterable of str
        The noisy channels (:func:`pilotdyn.simulation.experiment.noise_channel_names`).
    rate_crossover_hz : float, optional
        Hz: adds the route ``ID+KIN+RI`` (:func:`identify_noisy`).

    Returns
    -------
    NoiseStudyResult
    """
    from ..progress import progress_bar

    seed_list = tuple(range(int(seeds))) if np.isscalar(seeds) else tuple(int(s) for s in seeds)
    if not seed_list:
        raise PilotdynError("the noisy study needs at least one seed")
    eps = resolve_noise_level(level)
    scenario = load_preset(preset) if isinstance(preset, str) else preset
    if duration is not None:
        scenario = scenario.with_test(duration=float(duration))
    scenario = scenario.with_test(noise=replace(scenario.test.noise, level="none"))
    mech = scenario.model.build_mechanism()
    exact = run_scenario(scenario, progress=False, noise_level="none")
    workers = max(1, min(os.cpu_count() or 1, len(seed_list))) if workers is None else int(workers)
    results = []
    with progress_bar(len(seed_list), progress, desc=f"noise {level}", unit="seed") as bar:
        if workers == 1:
            _init_worker(mech, exact, level, law, preload, weights, channels, rate_crossover_hz)
            for s in seed_list:
                results.append(_run_seed(s))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                                     initargs=(mech, exact, level, law, preload, weights, channels,
                                               rate_crossover_hz)) as pool:
                for r in pool.map(_run_seed, seed_list):
                    results.append(r)
                    bar.update(1)
    return NoiseStudyResult(name=name, title=title or f"Noisy study, level {level}", level=level,
                            epsilon=eps, seeds=seed_list, duration=scenario.test.duration, preload=preload,
                            weights=weights, rows=_statistics(results, level), per_seed=tuple(results),
                            channels=channels if isinstance(channels, str) else ",".join(channels),
                            rate_crossover_hz=rate_crossover_hz)


def run_noise_case(name: str, seeds=20, duration: float | None = None, preload: str = "equilibrium",
                   workers: int | None = None, progress=None) -> NoiseStudyResult:
    """``pilotdyn paper --case table14`` / ``table16``: :func:`run_noise_study` on the case's level.

    Parameters
    ----------
    name : {'table14', 'table16', 'table14-all', 'table16-all'}
        The case (:data:`NOISE_CASES`): noise level ``low`` or ``high``, on the arm sensors'
        positions and orientations (the paper's) or on every channel (``-all``).
    seeds : int or sequence of int
        Number of seeds (0, 1, ..., seeds - 1) or the seeds themselves.
    duration : float, optional
        s, record length; default the preset's (30 s).
    preload : {'equilibrium', 'free'}
        Estimator (module docstring).
    workers : int, optional
        Processes; default ``os.cpu_count()`` (1 runs in this process).
    progress : bool, optional
        Progress bar over the seeds on standard error (default: when it is a terminal).

    Returns
    -------
    NoiseStudyResult
        With the case's ``name`` and title; weights ``inverse-variance``.

    Raises
    ------
    PilotdynError
        If ``name`` is not a noisy case.
    """
    if name not in NOISE_CASES:
        raise PilotdynError(f"unknown noisy case {name!r}; expected one of {', '.join(NOISE_CASES)}")
    title, level, channels, preset, crossover = NOISE_CASES[name]
    # the case's preset is table6 with its noise level: the exact record is the same
    return run_noise_study(level, seeds=seeds, duration=duration, preload=preload, workers=workers,
                           name=name, title=title, preset=preset, channels=channels, progress=progress,
                           rate_crossover_hz=crossover)


# --------------------------------------------------------------------------- table


def format_noise_table(result: NoiseStudyResult) -> str:
    """Tables 14/16 layout: joint, param, imposed, then per route mean identified value and
    mean ± std of the error % over seeds, and flags.

    Flags: ``MISSED`` the |mean error| exceeds the level's bound (10 % low, 25 % high), then
    ``covered`` when the mean standard error (in % of the imposed value) covers the mean error
    and ``NOT covered`` otherwise; ``poor n`` / ``NONPHYS n`` / ``corr n``: the
    identification's own flags (standard error > 10 % of the value; negative k or r;
    estimate correlated with another k or r by 0.95 or more) raised in n of the seeds.

    Parameters
    ----------
    result : NoiseStudyResult
        From :func:`run_noise_study` or :func:`run_noise_case`.

    Returns
    -------
    str
        The table, lines joined by newlines (no trailing newline); values in the units of
        each parameter (N m/rad, N m s/rad, N m), errors in %.
    """
    n = len(result.seeds)
    header = [["joint", "param.", "imposed"]]
    align = "llr"
    for route in result.routes:
        header[0] += [f"mean {route}", f"error % {route}", "se %", "flags"]
        align += "rrrl"
    body = []
    last = None
    for row in result.rows:
        pname = row["name"] if row["coordinate"] == "all" else f"{row['name']}_{row['coordinate']}"
        cells = [row["joint"] if row["joint"] != last else "", pname, cell_number(row["imposed"])]
        last = row["joint"]
        for route in result.routes:
            st = row[route]
            pm = "-" if st["error_mean"] is None else f"{cell_signed(st['error_mean'])} ± {st['error_std']:.2g}"
            flags = []
            if st["missed"]:
                covered = st["stderr_percent"] >= abs(st["error_mean"])
                flags.append("MISSED" + ("" if covered else "*"))
            for f, c in st["flags"].items():
                flags.append(FLAG_ABBREVIATIONS[f] + f" {c}")
            se = "-" if st.get("stderr_percent") is None else f"{st['stderr_percent']:.2g}"
            cells += [cell_number(st["value_mean"]), pm, se, ", ".join(flags)]
        body.append(cells)
    lines = [result.title,
             f"  {n} noise seeds, epsilon = {result.epsilon:g} on {result.channels} channels, record "
             f"{result.duration:g} s; mean ± std over seeds; estimator preload = {result.preload}, "
             f"K_c = {result.weights}"] + text_table(header, body, align)
    bound = BOUNDS.get(result.level)
    lines.append("  largest |mean error| of k and r: " + ", ".join(
        f"{r} {result.largest_error(r):.3g} %" for r in result.routes)
        + (f" (bound {bound:g} %)" if bound is not None else ""))
    lines.append("  power dissipated by the dampings along the record, error %: " + ", ".join(
        f"{r} {d['error_mean']:.3g} ± {d['error_std']:.2g} (se {d['stderr_percent']:.2g} %)"
        for r, d in ((r, result.damping_power(r)) for r in result.routes)))
    lines.append("  m0 rows: imposed = the equilibrium preload (minimum norm); ID = direct motion, "
                 "ID+KIN = kinematic reconstruction with inverse-variance K_c"
                 + ("; ID+KIN+RI = ID+KIN with the coordinates from the integrated gyroscope rates "
                    f"(crossover {result.rate_crossover_hz:g} Hz)" if RATE_ROUTE in result.routes else "")
                 + "; se % = mean standard error in % of the imposed value; MISSED = |mean error| "
                 "above the bound, MISSED* = and not covered by se; poor/NONPHYS/corr n = flag raised in "
                 "n seeds; corr = correlated with another k or r (|rho| >= 0.95)")
    return "\n".join(lines)
