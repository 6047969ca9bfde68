"""What the arm's impedance needs from the collective sensor and the excitation, before any test
(issue 17, item 5; the impedance of "What one test can tell").

The 2x2 impedance on the independent coordinates (collective, grip) is the quantity a measured
test determines best, and its off-diagonal (``K[01]``, ``R[01]``, the coupling of the hand's
grip into the collective) is the part the collective sensor limits: in the collective equation
its angle noise is differentiated twice (docs/measured.md, "What the off-diagonal needs of the
collective sensor"). Here the scenario's own test is simulated (gravity on) at each excitation
amplitude, exported as a measured set with the rig's imperfections and each collective sensor
(:func:`pilotdyn.io.measured.export_measured`, one seed per draw), imported with ``pilotdyn
import``'s defaults (the clock offset and the mountings estimated), reduced to the plain route's
motion and fitted as ``pilotdyn identify`` fits it
(:func:`pilotdyn.estimation.impedance.identify_impedance`); each entry's error against the
imposed law's impedance (:func:`pilotdyn.estimation.impedance.impedance_of_law`) is scored over
the seeds. ``bench/offdiag.py collective-sensor`` is the same machinery on 10 seeds of table6.

What one record delivers is the RMS error over seeds (bias and scatter together); the number
of records whose average has a standard error of the target is ``(SD / target)²``, which
averaging cannot bring below the bias (the mean error).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["COLLECTIVE_SENSORS", "AMPLITUDES", "ENTRIES", "TARGET_PERCENT", "ImpedanceRequirements",
           "ImpedanceRecord", "impedance_errors", "impedance_requirements", "sensor_label"]

#: (bits over the sensor's range, white noise in degrees RMS per sample), coarse to fine;
#: ``(0, 0.0)``: neither quantised nor noisy. The first is the MTx rig's of REALISTIC
#: (simulation/sensor_errors.py); 14 and 16 bits are common angle encoders' resolutions.
COLLECTIVE_SENSORS = ((12, 0.005), (14, 0.0015), (16, 0.0005), (0, 0.0))

#: factors of the scenario's seat RMS acceleration
AMPLITUDES = (1.0, 2.0)

#: the impedance's independent entries, in the order of every array here
ENTRIES = ("K[00]", "K[01]", "K[11]", "R[00]", "R[01]", "R[11]")

#: % error the issue asks of the impedance (mean over 10 seeds)
TARGET_PERCENT = 5.0


def sensor_label(bits: int, noise_deg: float) -> str:
    """A collective sensor's name: ``"12 bits, 0.005 deg"``, or ``"exact"`` for ``(0, 0.0)``.

    Parameters
    ----------
    bits : int
        Resolution over the rig's collective range (0: not quantised).
    noise_deg : float
        deg, white noise RMS per sample at the rig's acquisition rate.

    Returns
    -------
    str
    """
    if bits == 0 and noise_deg == 0.0:
        return "exact"
    return (f"{bits} bits" if bits else "not quantised") + f", {noise_deg:g} deg"


def _entries(K: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.array([K[0, 0], K[0, 1], K[1, 1], R[0, 0], R[0, 1], R[1, 1]])


@dataclass(frozen=True)
class ImpedanceRecord:
    """One virtual measured record's impedance, scored.

    Attributes
    ----------
    errors : ndarray of shape (6,)
        % of each entry of :data:`ENTRIES` (estimate minus the imposed law's, over its magnitude).
    bound : ndarray of shape (6,)
        % of each entry's magnitude: the record's information limit, the smallest standard
        deviation any unbiased estimator from its collective angle and grip rate can have
        (:func:`pilotdyn.validation.information.motion_bound`, the errors' spectra measured
        against the simulation).
    """

    errors: np.ndarray
    bound: np.ndarray


def impedance_errors(experiment, imperfections, seed: int, law: str, folder) -> ImpedanceRecord:
    """The impedance identified on one virtual measured record, and the record's information
    limit on it.

    Parameters
    ----------
    experiment : Experiment
        Simulated, gravity on (its truth gives the imposed law).
    imperfections : Imperfections
        The rig (``simulation.sensor_errors``).
    seed : int
        Seed of the export's draws.
    law : str
        The law ``pilotdyn identify`` is asked for (it chooses the route; the impedance does not
        depend on it).
    folder : str or os.PathLike
        An empty folder the measured set is written to.

    Returns
    -------
    ImpedanceRecord
    """
    from ..estimation.impedance import identify_impedance, impedance_of_law
    from ..estimation.route import choose_route, route_motion
    from ..io.importer import import_with_report
    from ..io.measured import export_measured, exported_truth
    from ..io.scenario import parse_body_model
    from ..validation.information import motion_bound

    g = np.asarray(experiment.truth.gravity, dtype=float)
    export_measured(experiment, folder, imperfections, seed=seed)
    exp, _ = import_with_report(Path(folder) / "metadata.toml")
    mech = parse_body_model(exp.scenario, "scenario").build_mechanism()
    motion = route_motion(mech, exp, choose_route(exp, law), g, None, progress=False)
    imp = identify_impedance(mech, motion, progress=False)
    K, R, _ = impedance_of_law(mech, experiment.truth.law, g)
    truth = _entries(np.asarray(K), np.asarray(R))
    est = _entries(np.asarray(imp.stiffness), np.asarray(imp.damping))
    q, v = exported_truth(experiment, imperfections, motion.time)
    bound = motion_bound(mech, experiment.truth.law, g, motion, q, v)
    return ImpedanceRecord(errors=100.0 * (est - truth) / np.abs(truth), bound=np.asarray(bound.percent))


@dataclass(frozen=True)
class ImpedanceRequirements:
    """The impedance's errors per excitation amplitude and collective sensor.

    Attributes
    ----------
    sensors : tuple of (int, float)
        (bits, noise in degrees) of each collective sensor tried, coarse to fine.
    amplitudes : tuple of float
        Factors of the scenario's seat RMS acceleration.
    rms_acceleration : float
        m/s^2, the scenario's seat RMS acceleration (factor 1).
    errors : ndarray of shape (n_amplitudes, n_sensors, seeds, 6)
        % error of each entry of :data:`ENTRIES` per record.
    bound : ndarray of shape (n_amplitudes, n_sensors, seeds, 6)
        % of each entry: each record's information limit (:class:`ImpedanceRecord`).
    duration : float
        s, the record's length (the excitation; the export puts a static interval first).
    imperfections : dict
        The rig's imperfections (``Imperfections.as_dict``), its collective sensor the one varied.
    target : float
        % error asked of one record (``needed``) and of the average (``records``).
    """

    sensors: tuple
    amplitudes: tuple
    rms_acceleration: float
    errors: np.ndarray
    bound: np.ndarray
    duration: float
    imperfections: dict
    target: float = TARGET_PERCENT

    @property
    def mean(self) -> np.ndarray:
        """% mean error over seeds, shape (n_amplitudes, n_sensors, 6): the bias."""
        return self.errors.mean(axis=2)

    @property
    def sd(self) -> np.ndarray:
        """% standard deviation over seeds (one record's scatter), shape (n_amplitudes, n_sensors, 6);
        zero with one seed."""
        s = self.errors.shape[2]
        return self.errors.std(axis=2, ddof=1) if s > 1 else np.zeros(self.mean.shape)

    @property
    def rms(self) -> np.ndarray:
        """% RMS error over seeds (what one record delivers), shape (n_amplitudes, n_sensors, 6)."""
        return np.sqrt(np.mean(self.errors**2, axis=2))

    @property
    def needed(self) -> dict:
        """{amplitude factor: {entry: label of the coarsest sensor from which on (it and every
        finer one tried) the RMS error is within the target, or None}}."""
        out = {}
        for a, amp in enumerate(self.amplitudes):
            ok = self.rms[a] <= self.target                          # (n_sensors, 6)
            by = {}
            for j, e in enumerate(ENTRIES):
                first = None
                for s in range(len(self.sensors) - 1, -1, -1):        # fine to coarse
                    if not ok[s, j]:
                        break
                    first = s
                by[e] = None if first is None else sensor_label(*self.sensors[first])
            out[amp] = by
        return out

    @property
    def bound_sd(self) -> np.ndarray:
        """% the information limit of one record, mean over seeds, shape (n_amplitudes,
        n_sensors, 6): no unbiased estimator from the record's collective angle and grip rate
        scatters less (:func:`pilotdyn.validation.information.motion_bound`)."""
        return self.bound.mean(axis=2)

    @property
    def records_at_bound(self) -> np.ndarray:
        """Records whose average could reach a standard error of the target at best,
        ``ceil((bound_sd/target)²)`` (at least 1), shape (n_amplitudes, n_sensors, 6)."""
        from ..validation.information import records_for_standard_error

        return records_for_standard_error(self.bound_sd, self.target)

    @property
    def records(self) -> np.ndarray:
        """Records whose average has a standard error of the target, ``ceil((SD/target)²)`` (at
        least 1), shape (n_amplitudes, n_sensors, 6); it cannot remove the mean error."""
        from ..validation.information import records_for_standard_error

        return records_for_standard_error(self.sd, self.target)

    def to_dict(self) -> dict:
        """The ``impedance_requirements`` entry of design.json."""
        labels = [sensor_label(*s) for s in self.sensors]
        table = []
        for a, amp in enumerate(self.amplitudes):
            for s, lab in enumerate(labels):
                table.append({"amplitude_factor": amp, "rms_acceleration": amp * self.rms_acceleration,
                              "collective_sensor": lab, "bits": self.sensors[s][0],
                              "noise_deg": self.sensors[s][1],
                              "mean_percent": dict(zip(ENTRIES, self.mean[a, s].tolist())),
                              "sd_percent": dict(zip(ENTRIES, self.sd[a, s].tolist())),
                              "rms_percent": dict(zip(ENTRIES, self.rms[a, s].tolist())),
                              "records_for_target": dict(zip(ENTRIES, self.records[a, s].tolist())),
                              "bound_sd_percent": dict(zip(ENTRIES, self.bound_sd[a, s].tolist())),
                              "records_at_bound": dict(zip(ENTRIES, self.records_at_bound[a, s].tolist()))})
        return {"method": "the scenario's test (gravity on) exported as a measured set with the rig's "
                          "imperfections and each collective sensor, imported with pilotdyn import's defaults, "
                          "plain route, identify_impedance; errors against the imposed law's impedance over "
                          "the seeds (docs/measured.md); bound_sd_percent: each record's information limit, "
                          "the Cramér-Rao bound of its collective angle and grip rate with their error spectra "
                          "measured against the simulation (validation.information.motion_bound)",
                "target_percent": self.target, "duration_s": self.duration, "seeds": int(self.errors.shape[2]),
                "entries": list(ENTRIES), "imperfections": dict(self.imperfections), "table": table,
                "needed": {str(a): v for a, v in self.needed.items()},
                "errors_percent": self.errors.tolist(), "bound_percent": self.bound.tolist()}

    def lines(self) -> list:
        """The table for the screen: mean ± SD of each entry per amplitude and sensor."""
        n = self.errors.shape[2]
        out = [f"  the impedance on the independent coordinates, per collective sensor ({self.duration:g} s "
               f"record, {n} seeds, the rig's other imperfections; % error mean ± SD over seeds; "
               f"target {self.target:g} %):",
               f"  {'seat m/s^2':<11}{'collective sensor':<22}" + "".join(f"{e:>14}" for e in ENTRIES)]
        for a, amp in enumerate(self.amplitudes):
            for s, sen in enumerate(self.sensors):
                cells = [f"{m:+.1f} ± {d:.1f}" for m, d in zip(self.mean[a, s], self.sd[a, s])]
                out.append(f"  {amp * self.rms_acceleration:<11.3g}{sensor_label(*sen):<22}"
                           + "".join(f"{c:>14}" for c in cells))
        off = [ENTRIES.index("K[01]"), ENTRIES.index("R[01]")]
        for a, (amp, by) in enumerate(self.needed.items()):
            worst = [e for e in ENTRIES if by[e] is None]
            out.append(f"  at {amp * self.rms_acceleration:g} m/s^2 one record meets {self.target:g} % RMS with: "
                       + ", ".join(f"{e} {by[e]}" for e in ENTRIES if by[e] is not None)
                       + (f"; not with any sensor tried: {', '.join(worst)}" if worst else ""))
            if n > 1:
                out.append(f"    records whose mean has a {self.target:g} % standard error, with the "
                           f"{sensor_label(*self.sensors[0])} sensor: "
                           + ", ".join(f"{ENTRIES[j]} {self.records[a, 0, j]}" for j in off)
                           + " (averaging does not remove a bias; the seeds' mean error ± its standard error: "
                           + ", ".join(f"{ENTRIES[j]} {self.mean[a, 0, j]:+.1f} ± {self.sd[a, 0, j] / np.sqrt(n):.1f} %"
                                       for j in off) + ")")
            out.append(f"    information limit of one record (the Cramér-Rao bound of its collective angle and grip "
                       f"rate: no unbiased estimator scatters less), with the "
                       f"{sensor_label(*self.sensors[0])} sensor: "
                       + ", ".join(f"{ENTRIES[j]} {self.bound_sd[a, 0, j]:.1f} %" for j in off)
                       + (", the fit's SD " + ", ".join(f"{self.sd[a, 0, j]:.1f} %" for j in off) if n > 1 else "")
                       + f"; a mean's {self.target:g} % standard error needs at least "
                       + ", ".join(f"{ENTRIES[j]} {self.records_at_bound[a, 0, j]}" for j in off) + " records")
        return out


def impedance_requirements(scenario, law: str, imperfections=None, seeds: int = 4,
                           sensors=COLLECTIVE_SENSORS, amplitudes=AMPLITUDES, duration: float | None = None,
                           progress=None) -> ImpedanceRequirements:
    """Measure what the impedance needs of the collective sensor and the excitation (module
    docstring).

    Parameters
    ----------
    scenario : Scenario
        Its body model and test (the test's gravity is turned on: a rig has it).
    law : str
        The law ``pilotdyn identify`` will be asked for (it chooses the route).
    imperfections : Imperfections, optional
        The rig; its collective sensor is replaced by each of ``sensors`` (default REALISTIC).
    seeds : int
        Records per amplitude and sensor (the same seeds for every sensor: the differences are
        the sensor's).
    sensors : sequence of (int, float)
        (bits over the rig's collective range, noise in degrees RMS), coarse to fine.
    amplitudes : sequence of float
        Factors of the scenario's seat RMS acceleration (each one a new simulation).
    duration : float, optional
        s, the record's length (default: the scenario's test).
    progress : bool, optional

    Returns
    -------
    ImpedanceRequirements
    """
    from ..errors import PilotdynError
    from ..model.dynamics import gravity_vector
    from ..progress import progress_bar
    from ..simulation.run import run_scenario
    from ..simulation.sensor_errors import REALISTIC

    imp = REALISTIC if imperfections is None else imperfections
    if seeds < 1:
        raise PilotdynError(f"the impedance requirements need at least 1 seed, got {seeds}")
    amplitudes = tuple(float(a) for a in amplitudes)
    if not amplitudes or any(not (np.isfinite(a) and a > 0) for a in amplitudes):
        raise PilotdynError(f"the excitation amplitude factors must be positive, got {list(amplitudes)}")
    sensors = tuple((int(b), float(n)) for b, n in sensors)
    test = scenario.test
    base = scenario.with_test(gravity=gravity_vector(True),
                              **({} if duration is None else {"duration": float(duration)}))
    errors = np.empty((len(amplitudes), len(sensors), seeds, len(ENTRIES)))
    bound = np.empty_like(errors)
    with progress_bar(float(len(amplitudes) * len(sensors) * seeds), progress, desc="impedance requirements",
                      unit="records") as bar:
        for a, amp in enumerate(amplitudes):
            exc = replace(test.excitation, rms_acceleration=amp * test.excitation.rms_acceleration)
            exp = run_scenario(base.with_test(excitation=exc), progress=False, noise_level="none")
            for s, (bits, noise) in enumerate(sensors):
                rig = replace(imp, collective_bits=bits, collective_noise_deg=noise)
                for k in range(seeds):
                    with tempfile.TemporaryDirectory(prefix="pilotdyn-impedance-") as d:
                        rec = impedance_errors(exp, rig, k, law, d)
                    errors[a, s, k], bound[a, s, k] = rec.errors, rec.bound
                    bar.update(1)
    return ImpedanceRequirements(sensors=sensors, amplitudes=amplitudes,
                                 rms_acceleration=float(test.excitation.rms_acceleration), errors=errors, bound=bound,
                                 duration=float(base.test.duration), imperfections=imp.as_dict())
