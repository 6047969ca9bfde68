"""What a per-joint law needs from the sensors (issue 17, item 5), before any test.

One error family at a time (gyroscope noise, accelerometer noise, mounting error, orientation
error), at growing levels, the scenario's own record is corrupted, reconstructed (kinematic
route, positions down-weighted as for imported files: it reproduces the exact parameters
when the error vanishes) and identified; for each per-joint k and r the largest level at which
it and every smaller level tested keep the error within :data:`BOUNDS` (10 % for k, 25 % for
r) is the sensor accuracy the parameter needs. ``bench/requirements.py`` runs the same
machinery on longer records, more seeds and the excitation amplitude (docs/measured.md);
``pilotdyn design`` reports it for its scenario and law.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["FAMILIES", "BOUNDS", "SensorRequirements", "corrupt", "parameter_errors", "sensor_requirements",
           "MTX"]

DEG = np.pi / 180.0

#: name: (levels, unit) -- growing levels of each error family
FAMILIES = {
    "gyroscope noise": ((0.0003, 0.001, 0.003, 0.01, 0.03, 0.1), "deg/s/sqrt(Hz)"),
    "accelerometer noise": ((0.00002, 0.0002, 0.002, 0.02), "m/s^2/sqrt(Hz)"),
    "mounting error": ((0.003, 0.01, 0.03, 0.1, 0.3, 1.0), "deg"),
    "orientation error": ((0.001, 0.003, 0.01, 0.03, 0.1, 1.0), "deg RMS"),
}

#: the MTx of the paper's rig, per family (simulation/sensor_errors.py REALISTIC; orientation:
#: the fused orientation's error over the excitation measured on table6, docs/measured.md)
MTX = {"gyroscope noise": 0.1, "accelerometer noise": 0.002, "mounting error": 0.5, "orientation error": 1.0}

#: % error allowed per parameter name
BOUNDS = {"k": 10.0, "r": 25.0}


def corrupt(experiment, family: str, level: float, rng: np.random.Generator):
    """The experiment with one error family at ``level`` (its unit in :data:`FAMILIES`).

    Parameters
    ----------
    experiment : Experiment
        Simulated.
    family : str
        A key of :data:`FAMILIES`: white noise of the given one-sided density on every
        gyroscope (accelerometer) axis; each sensor's mounting told to the identification
        off by ``level`` degrees about a random axis; white orientation error of ``level``
        degrees RMS (rotation vector per sample).
    level : float
    rng : numpy.random.Generator

    Returns
    -------
    Experiment
    """
    from ..model.sensors import ImuChannels, ImuMount

    rate = experiment.sample_rate
    imus, mounts = dict(experiment.imus), experiment.mounts
    if family == "gyroscope noise":
        sigma = level * DEG * np.sqrt(rate / 2.0)
        imus = {k: replace(c, angular_velocity=c.angular_velocity + rng.normal(0, sigma, c.angular_velocity.shape))
                for k, c in imus.items()}
    elif family == "accelerometer noise":
        sigma = level * np.sqrt(rate / 2.0)
        imus = {k: replace(c, specific_force=c.specific_force + rng.normal(0, sigma, c.specific_force.shape))
                for k, c in imus.items()}
    elif family == "mounting error":
        def off(m):
            axis = rng.normal(size=3)
            err = Rotation.from_rotvec(axis / np.linalg.norm(axis) * level * DEG)
            return ImuMount(m.name, m.segment, m.offset, (Rotation.from_rotvec(m.rotation) * err).as_rotvec())
        mounts = tuple(off(m) for m in mounts)
    elif family == "orientation error":
        def noisy(c):
            rot = Rotation.from_quat(c.orientation[:, [1, 2, 3, 0]])
            e = Rotation.from_rotvec(rng.normal(0, level * DEG / np.sqrt(3), (len(rot), 3)))
            q = (rot * e).as_quat()[:, [3, 0, 1, 2]]
            return ImuChannels(c.position, q, c.specific_force, c.angular_velocity)
        imus = {k: noisy(c) for k, c in imus.items()}
    else:
        raise ValueError(f"unknown error family {family!r}")
    return replace(experiment, imus=imus, mounts=mounts)


def parameter_errors(scenario, experiment, kind: str, gravity) -> dict:
    """{"joint k"/"joint r": % error} of the law identified on the kinematic route.

    A fresh mechanism per call: ``add_imu_frames`` reuses a frame of the same name, so a
    mechanism shared across runs would keep the first run's mounting.

    Parameters
    ----------
    scenario : Scenario
        Gives the body model.
    experiment : Experiment
        Simulated (its truth gives the imposed law).
    kind : str
        The law identified.
    gravity : ndarray of shape (3,)
        m/s^2, world.

    Returns
    -------
    dict
        Only the per-joint k and r the imposed law has.
    """
    from ..estimation.identification import identify_power_balance
    from ..estimation.reconstruction import ReconstructionWeights, reconstruct

    mech = scenario.model.build_mechanism()
    motion = reconstruct(mech, experiment, ReconstructionWeights(position=1e-6), gravity=gravity, progress=False)
    res = identify_power_balance(mech, motion, kind, gravity).to_dict(experiment.truth.law)
    return {f"{p['joint']} {p['name']}" + ("" if p["coordinate"] == "all" else f"_{p['coordinate']}"):
            p["error_percent"] for p in res["parameters"]
            if p["name"] in BOUNDS and p.get("error_percent") is not None}


@dataclass(frozen=True)
class SensorRequirements:
    """Per parameter and error family, the largest level tested that keeps it within its bound.

    Attributes
    ----------
    levels : dict
        {family: tuple of levels tested} (units in ``units``).
    units : dict
        {family: unit}.
    errors : dict
        {family: list (per level tested) of {parameter: largest |error| % over seeds}};
        a family's levels stop once every parameter has failed.
    needed : dict
        {parameter: {family: level or None}}: None when even the smallest level fails.
    duration : float
        s, record length used.
    seeds : int
    """

    levels: dict
    units: dict
    errors: dict
    needed: dict
    duration: float
    seeds: int

    def to_dict(self) -> dict:
        """The ``sensor_requirements`` entry of design.json."""
        return {"method": "one error family at a time on the scenario's record (kinematic route); per "
                          "parameter the largest level at which it and every smaller level stay within "
                          f"{BOUNDS['k']:g} % (k) / {BOUNDS['r']:g} % (r); null: not even the smallest "
                          "level (docs/measured.md)",
                "duration_s": self.duration, "seeds": self.seeds, "units": dict(self.units),
                "levels": {k: list(v) for k, v in self.levels.items()}, "errors_percent": self.errors,
                "needed": self.needed, "mtx": dict(MTX)}

    def lines(self) -> list:
        """The table for the screen."""
        fams = list(self.levels)
        out = [f"  sensor accuracy each per-joint parameter needs ({self.duration:g} s record, kinematic route; "
               f"MTx: " + ", ".join(f"{MTX[f]:g} {self.units[f]}" for f in fams) + "):",
               f"  {'parameter':<16}" + "".join(f"{f[:22]:>24}" for f in fams)]
        for p, by in self.needed.items():
            cells = []
            for f in fams:
                v = by[f]
                cells.append(f"< {self.levels[f][0]:g}" if v is None else f"{v:g}")
            out.append(f"  {p:<16}" + "".join(f"{c:>24}" for c in cells))
        return out


def sensor_requirements(scenario, kind: str, duration: float = 10.0, seeds: int = 1,
                        progress=None) -> SensorRequirements:
    """Measure what each per-joint parameter needs from the sensors (module docstring).

    Parameters
    ----------
    scenario : Scenario
        Its test, shortened to ``duration``, is simulated once (noise-free).
    kind : str
        The law identified.
    duration : float
        s.
    seeds : int
        Draws per level (the largest |error| over them is kept).
    progress : bool, optional

    Returns
    -------
    SensorRequirements
    """
    from ..progress import progress_bar
    from ..simulation.run import run_scenario

    base = scenario.with_test(duration=duration)
    exp = run_scenario(base, progress=False)
    g = np.asarray(exp.truth.gravity, dtype=float)
    exact = parameter_errors(base, exp, kind, g)
    params = list(exact)
    errors, needed = {}, {p: {} for p in params}
    with progress_bar(sum(len(v[0]) for v in FAMILIES.values()) * seeds, progress, desc="sensor requirements",
                      unit="run") as bar:
        for fam, (levels, _) in FAMILIES.items():
            errors[fam] = []
            ok = {p: True for p in params}
            for p in params:
                needed[p][fam] = None
            for lv in levels:
                if not any(ok.values()):
                    break                              # every parameter has failed: no larger level helps
                runs = [parameter_errors(base, corrupt(exp, fam, lv, np.random.default_rng(s)), kind, g)
                        for s in range(seeds)]
                worst = {p: float(max(abs(r[p]) for r in runs)) for p in params}
                errors[fam].append(worst)
                for p in params:
                    if ok[p] and worst[p] <= BOUNDS[p.split()[1].split("_")[0]]:
                        needed[p][fam] = lv
                    else:
                        ok[p] = False
                bar.update(seeds)
    return SensorRequirements(levels={f: v[0] for f, v in FAMILIES.items()},
                              units={f: v[1] for f, v in FAMILIES.items()}, errors=errors, needed=needed,
                              duration=float(duration), seeds=int(seeds))
