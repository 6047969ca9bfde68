"""Where the off-diagonal impedance errors of the virtual measured test come from (issue 17, item 4).

table6's experiment exported with one family of imperfections at a time (the others as
``perfect`` leaves them: ``FAMILY``), or with every family but one (``all-but-FAMILY``),
imported with ``pilotdyn import``'s defaults and reduced to the plain route's gyro motion; the
2x2 impedance on the independent coordinates (``estimation.impedance.identify_impedance``, as
``pilotdyn identify`` makes it) is scored against the imposed law's. Without the chain
bootstrap and the uncertainty parts, which do not move the estimate: a few seconds per record.

Modes (each prints mean ± SD over the seeds of the % errors of K00 K01 K11 R00 R01 R11):

* ``families``: the families (``--families all`` or a comma list of names in FAMILIES and
  ``all-but-NAME``);
* ``oracle``: ``--families`` records imported as they are, with the true clock offset, with the
  true mountings (rotation and offset), and with both (metadata edited; the truth is truth.json);
* ``swap``: the gyro motion of records imported with the true clock offset, with its
  coordinates (q), rates (v), accelerations (a) or the seat acceleration (s) replaced by the
  simulation's own (any combination, ``--swaps``): which stage's error the impedance carries;
* ``shift``: the seat acceleration moved by ±0.1, ±0.2 ms against the motion (spline): the
  timing sensitivity of each entry;
* ``accelerometers``: the gyro motion with its accelerations from the accelerometers
  (``estimation.smoother.accelerometer_accelerations``) instead of the differentiated rates, on
  records imported with the true clock offset: with the true mountings (from truth.json), the
  true mountings moved by a small offset or rotation of random direction (the accuracy a
  mounting calibration would need), with the true mountings and the simulation's coordinates
  (the smoothed rates kept) or the grip coordinate held below 0.15 Hz instead of 0.05 Hz, and
  the import's own mountings with and without the in-record
  mounting fit;
* ``lowpass``: the gyro motion with its rates low-passed at 25 Hz before differentiation and
  the impedance's equations over the whole band (the defaults until 2026-12-24) against the
  defaults (the import's anti-alias cut-off, the equations band-limited to the excitation)
  (``--families``, default ``gyro-noise,realistic``; true clock);
* ``collective-sensor``: ``realistic`` with the collective sensor of ``COLLECTIVE_SENSORS``
  (bits, noise), imported as it is, through the plain route: what the off-diagonal needs of it;
* ``xsens-rate``: ``realistic`` with the Xsens output rate of ``XSENS_RATES``, imported as it
  is, through the plain route and the unweighted fit: what a higher output rate gives;
* ``gyro-noise``: ``realistic`` with better gyroscopes (``GYRO_NOISE_DPS``): the plain route,
  each fit forced, and the motion's collective share (which chooses the coupling);
* ``weighted``: a prototype fit (``_noise_weighted_iv``, with variants the library does not
  have) that weights each equation per frequency by its residual's modelled noise, against the
  library's unweighted fit and its default (true clock);
* ``bound``: the information limit of each record on the impedance
  (``validation.information.motion_bound``: the Cramér-Rao bound of its collective angle and
  grip rate, with their error spectra measured against the simulation) beside the plain
  route's scatter over the seeds, the standard error a 10 records' mean could reach at best,
  and the records a 5 % standard error needs at best, and the bound of an estimator that does
  not use the coupling's symmetry (``coupling="free"``, as the noise-weighted fit reads it from
  the collective equation), and the bound with the gyroscopes' own collective rate as a third
  channel (its noise from the rig's gyroscope density through the rate model) (``--families``,
  default ``realistic``);
* ``measured DIR``: the per-seed RESULT.json of ``bench/measured.py -o DIR``: each entry's mean
  error over seeds, its standard error, coverage of the 95 % intervals, and the off-diagonal
  errors relative to the matrix's scale (its 2-norm, and sqrt(K00 K11)).

Usage: PYTHONPATH=src python3 bench/offdiag.py MODE [--seeds 3] [--families all] [-o /tmp/offdiag]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from pilotdyn.cli import main
from pilotdyn.estimation.impedance import REDUCED_COORDINATES, identify_impedance, impedance_of_law
from pilotdyn.estimation.route import choose_route, route_motion
from pilotdyn.io.hdf5 import read_experiment
from pilotdyn.io.importer import import_with_report
from pilotdyn.io.measured import export_measured
from pilotdyn.io.scenario import parse_body_model
from pilotdyn.model.mechanism import COORDINATES
from pilotdyn.simulation.sensor_errors import PERFECT, REALISTIC

R = REALISTIC
FAMILIES = {
    "none": {},
    "mounting": {"mounting_rotation_deg": R.mounting_rotation_deg, "mounting_offset": R.mounting_offset},
    "clock": {"clock_offset": R.clock_offset},
    "orientation": {"exact_orientation": False, "initial_heading_error_deg": R.initial_heading_error_deg},
    "gyro-noise": {"gyro_noise_density_dps": R.gyro_noise_density_dps},
    "gyro-bias": {"gyro_bias_dps": R.gyro_bias_dps, "gyro_bias_instability_dps": R.gyro_bias_instability_dps},
    "acc": {"acc_noise_density": R.acc_noise_density, "acc_bias": R.acc_bias,
            "acc_bias_instability": R.acc_bias_instability},
    "collective": {"collective_bits": R.collective_bits, "collective_noise_deg": R.collective_noise_deg},
    "quantisation": {"collective_bits": R.collective_bits},
    "collective-noise": {"collective_noise_deg": R.collective_noise_deg},
    "seat-acc": {"seat_acc_noise_density": R.seat_acc_noise_density},
    "packets": {"dropped_packets": R.dropped_packets},
    "realistic": None,
}
LABELS = ("K00", "K01", "K11", "R00", "R01", "R11")
_IND = [COORDINATES.index(c) for c in REDUCED_COORDINATES]
Z95 = 1.959963984540054


#: collective sensors of the ``collective-sensor`` mode: (bits over the 60 deg range, RMS noise deg)
COLLECTIVE_SENSORS = ((12, 0.005), (14, 0.0015), (16, 0.0005), (18, 0.00015), (0, 0.0))

#: Xsens output rates of the ``xsens-rate`` mode, Hz (an MTx outputs calibrated inertial data at
#: up to 512 Hz: MTi and MTx User Manual MT0100P rev. N, section 4.2)
XSENS_RATES = (100, 200, 400)

#: gyroscope noise densities of the ``gyro-noise`` mode, deg/s/sqrt(Hz) (0.1: the MTx's)
GYRO_NOISE_DPS = (0.1, 0.03, 0.01, 0.003)


def imperfections(family):
    """``perfect`` with one family's fields at their ``realistic`` values, or ``realistic``
    with one family's at their ``perfect`` values (``all-but-FAMILY``), or ``realistic`` with
    another collective sensor (``realistic-collective-BITS-NOISEDEG``)."""
    if family.startswith("realistic-gyro-"):
        return replace(REALISTIC, gyro_noise_density_dps=float(family[len("realistic-gyro-"):]))
    if family.startswith("realistic-rate-"):
        return replace(REALISTIC, xsens_rate_hz=float(family[len("realistic-rate-"):]))
    if family.startswith("realistic-collective-"):
        bits, noise = family[len("realistic-collective-"):].split("-")
        return replace(REALISTIC, collective_bits=int(bits), collective_noise_deg=float(noise))
    if family.startswith("all-but-"):
        return replace(REALISTIC, **{k: getattr(PERFECT, k) for k in FAMILIES[family[8:]]})
    spec = FAMILIES[family]
    return REALISTIC if spec is None else replace(PERFECT, **spec)


def _vec(imp):
    K, Rm = np.asarray(imp.stiffness), np.asarray(imp.damping)
    return np.array([K[0, 0], K[0, 1], K[1, 1], Rm[0, 0], Rm[0, 1], Rm[1, 1]])


class Bench:
    def __init__(self, folder: Path):
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        sim = folder / "table6.h5"
        if not sim.exists():
            main(["simulate", "--preset", "table6", "-o", str(sim)])
        self.sim = read_experiment(sim)
        mech = parse_body_model(self.sim.scenario, "scenario").build_mechanism()
        self.gravity = np.asarray(self.sim.truth.gravity, dtype=float)
        K, Rm, _ = impedance_of_law(mech, self.sim.truth.law, self.gravity)
        self.truth = np.array([K[0, 0], K[0, 1], K[1, 1], Rm[0, 0], Rm[0, 1], Rm[1, 1]])

    def exported(self, family, seed, sim=None) -> Path:
        d = self.folder / f"{family}-{seed}"
        if not (d / "metadata.toml").exists():
            export_measured(self.sim if sim is None else sim, d, imperfections(family), seed=seed)
        return d

    def simulated_at(self, rate: float):
        """table6 simulated at ``rate`` Hz (the bench's own simulation when 200 Hz)."""
        if rate == self.sim.sample_rate:
            return self.sim
        path = self.folder / f"table6-{rate:g}Hz.h5"
        if not path.exists():
            from pilotdyn.io.hdf5 import write_experiment
            from pilotdyn.io.scenario import load_preset
            from pilotdyn.simulation.run import run_scenario

            write_experiment(path, run_scenario(load_preset("table6").with_test(sample_rate=float(rate)),
                                                progress=False))
        return read_experiment(path)

    def variant(self, family, seed, clock=False, mounting=False) -> Path:
        """The exported set with the true clock offset and/or the true mountings in its metadata."""
        src = self.exported(family, seed)
        if not (clock or mounting):
            return src
        d = self.folder / f"{family}-{seed}-{'clock' if clock else ''}{'mount' if mounting else ''}"
        if d.exists():
            shutil.rmtree(d)
        shutil.copytree(src, d)
        truth = json.loads((d / "truth.json").read_text())
        text = (d / "metadata.toml").read_text()
        if clock:
            text = text.replace('clock_offset = "estimate"', f'clock_offset = {truth["clock_offset"]!r}')
        if mounting:
            text = text.replace('mounting = "kinematic"', 'mounting = "metadata"')
            for name, s in truth["sensors"].items():
                block = re.search(rf"\[sensors\.{name}\]\n(.*?)\n\n", text, re.S).group(0)
                new = re.sub(r"offset = \[.*?\]", "offset = " + json.dumps(s["offset"]), block, count=1)
                new = re.sub(r"rotation_deg = \[.*?\]", "rotation_deg = " + json.dumps(s["rotation_deg"]), new)
                text = text.replace(block, new)
        (d / "metadata.toml").write_text(text)
        return d

    def motion(self, folder: Path):
        exp, report = import_with_report(folder / "metadata.toml")
        mech = parse_body_model(exp.scenario, "scenario").build_mechanism()
        route = choose_route(exp, "lvi-bias")
        return mech, exp, route_motion(mech, exp, route, self.gravity, None, progress=False), report

    def error(self, mech, motion):
        return 100 * (_vec(identify_impedance(mech, motion)) - self.truth) / np.abs(self.truth)

    def truth_on(self, time):
        """The simulation's motion and seat acceleration on the imported (Xsens) time base: the
        export puts the static interval first."""
        shift = REALISTIC.static_duration

        def on(x):
            return np.column_stack([np.interp(time, self.sim.time + shift, x[:, j], left=x[0, j], right=x[-1, j])
                                    for j in range(x.shape[1])])
        t = self.sim.truth
        return on(t.q), on(t.v), on(t.a), on(self.sim.seat_acceleration)


def _row(name, errs):
    errs = np.asarray(errs)
    sd = errs.std(axis=0, ddof=1) if len(errs) > 1 else np.zeros(errs.shape[1])
    return f"| {name} | " + " | ".join(f"{m:+.1f} ± {s:.1f}" for m, s in zip(errs.mean(axis=0), sd)) + " |"


def _header(first):
    return f"| {first} | " + " | ".join(f"{k} %" for k in LABELS) + " |\n|---|" + "---|" * len(LABELS)


def families(b: Bench, names, seeds):
    print(_header("family (mean ± SD over seeds)"))
    for fam in names:
        errs = []
        for s in seeds:
            mech, _, motion, _ = b.motion(b.exported(fam, s))
            errs.append(b.error(mech, motion))
        print(_row(fam, errs), flush=True)


def oracle(b: Bench, names, seeds):
    print(_header("import (mean ± SD over seeds)"))
    for fam in names:
        for label, clock, mounting in (("as is", False, False), ("true clock", True, False),
                                       ("true mounting", False, True), ("true clock and mounting", True, True)):
            errs = []
            for s in seeds:
                mech, _, motion, _ = b.motion(b.variant(fam, s, clock, mounting))
                errs.append(b.error(mech, motion))
            print(_row(f"{fam}, {label}", errs), flush=True)


def swap(b: Bench, names, seeds, swaps):
    print(_header("true clock; replaced by the simulation's (mean ± SD)"))
    for fam in names:
        rows = {w: [] for w in swaps}
        for s in seeds:
            mech, exp, motion, _ = b.motion(b.variant(fam, s, clock=True))
            q, v, a, seat = b.truth_on(exp.time)
            for w in swaps:
                m = motion
                for key, value in (("q", q), ("v", v), ("a", a)):
                    if key in w:
                        m = replace(m, **{key: value})
                if "s" in w:
                    m = replace(m, seat_acceleration=seat)
                rows[w].append(b.error(mech, m))
        for w in swaps:
            print(_row(f"{fam}: {'nothing' if w == '-' else w}", rows[w]), flush=True)


def shift(b: Bench, names, seeds):
    from scipy.interpolate import make_interp_spline

    print(_header("seat acceleration moved by (mean over seeds)"))
    for fam in names:
        rows = {d: [] for d in (-0.2e-3, -0.1e-3, 0.0, 0.1e-3, 0.2e-3)}
        for s in seeds:
            mech, _, motion, _ = b.motion(b.exported(fam, s))
            spline = make_interp_spline(motion.time, motion.seat_acceleration, k=5)
            for d in rows:
                rows[d].append(b.error(mech, replace(motion, seat_acceleration=spline(motion.time + d))))
        for d, e in rows.items():
            print(_row(f"{fam}: {1e3 * d:+.1f} ms", e), flush=True)


def accelerometers(b: Bench, names, seeds):
    from scipy.signal import butter, sosfiltfilt
    from scipy.spatial.transform import Rotation

    from pilotdyn.estimation.smoother import accelerometer_accelerations, gyro_motion
    from pilotdyn.model.sensors import ImuMount

    def unit(rng):
        u = rng.standard_normal(3)
        return u / np.linalg.norm(u)

    offsets_mm, rotations_deg = (0.25, 0.5, 1.0, 2.0), (0.05, 0.1, 0.3)
    print(_header("true clock; accelerations from (mean ± SD over seeds)"))
    for fam in names:
        rows, errors = {}, {}
        for s in seeds:
            mech, exp, motion, _ = b.motion(b.variant(fam, s, clock=True, mounting=True))
            rng = np.random.default_rng(1000 + s)

            def acc(mounts=None, iterations=0):
                e = exp if mounts is None else replace(exp, mounts=mounts)
                return accelerometer_accelerations(mech, e, motion, b.gravity, iterations=iterations)

            rows.setdefault("the gyroscopes (the plain route)", []).append(b.error(mech, motion))
            acc_motion = acc()[0]                                    # source "...+acc": the unweighted fit
            a_acc = acc_motion.a
            rows.setdefault("the accelerometers, true mounting", []).append(b.error(mech, acc_motion))
            q_true, _, a_true, _ = b.truth_on(exp.time)
            band = butter(4, [0.2, 10.0], btype="bandpass", fs=exp.sample_rate, output="sos")
            # after the rest and off the ends, cut before the band-pass: a differentiated rate's end
            # sample, tens of rad/s^2 off, would otherwise ring through the filter for seconds
            rate = exp.sample_rate
            seg, inner = slice(int(4 * rate), -int(rate)), slice(int(2 * rate), -int(1 * rate))
            for label, a_est in (("gyroscopes", motion.a), ("accelerometers", a_acc)):
                err = sosfiltfilt(band, (a_est - a_true)[seg], axis=0)[inner][:, [COORDINATES.index("collective"),
                                                                                  COORDINATES.index("grip")]]
                errors.setdefault(f"band {label}", []).append(np.sqrt(np.mean(err**2, axis=0)))
            rows.setdefault("the accelerometers, true mounting, the simulation's coordinates q", []).append(
                b.error(mech, replace(acc_motion, q=q_true)))
            held = gyro_motion(mech, exp, crossover_hz=0.15, accelerations="accelerometers", gravity=b.gravity)
            rows.setdefault("the accelerometers, true mounting, grip coordinate held below 0.15 Hz", []).append(
                b.error(mech, held))
            for mm in offsets_mm:
                moved = tuple(ImuMount(m.name, m.segment, np.asarray(m.offset) + 1e-3 * mm * unit(rng), m.rotation)
                              for m in exp.mounts)
                rows.setdefault(f"the accelerometers, true mounting, offset {mm:g} mm off", []).append(
                    b.error(mech, acc(moved)[0]))
            for deg in rotations_deg:
                moved = tuple(ImuMount(m.name, m.segment, m.offset, (Rotation.from_rotvec(m.rotation) * Rotation.from_rotvec(
                    np.radians(deg) * unit(rng))).as_rotvec()) for m in exp.mounts)
                rows.setdefault(f"the accelerometers, true mounting, rotation {deg:g} deg off", []).append(
                    b.error(mech, acc(moved)[0]))
            folder = b.variant(fam, s, clock=True)
            mech, exp, motion, _ = b.motion(folder)
            rows.setdefault("the accelerometers, the import's mounting", []).append(b.error(mech, acc()[0]))
            fitted_motion, fitted = acc(iterations=2)
            rows.setdefault("the accelerometers, the import's mounting + in-record fit", []).append(
                b.error(mech, fitted_motion))
            truth = json.loads((folder / "truth.json").read_text())["sensors"]
            for label, mounts in (("import", exp.mounts), ("fit", fitted)):
                for m in mounts:
                    t = truth[m.name]
                    errors.setdefault(label, []).append((
                        1e3 * np.linalg.norm(np.asarray(m.offset) - t["offset"]),
                        np.degrees((Rotation.from_rotvec(np.radians(t["rotation_deg"])).inv()
                                    * Rotation.from_rotvec(m.rotation)).magnitude())))
        for k, e in rows.items():
            print(_row(f"{fam}: {k}", e), flush=True)
        for label in ("gyroscopes", "accelerometers"):
            e = np.array(errors[f"band {label}"])
            print(f"\n{fam}: 0.2-10 Hz RMS error of the accelerations from the {label} (true mounting), mean over "
                  f"seeds: collective {e[:, 0].mean():.3f}, grip {e[:, 1].mean():.3f} rad/s^2")
        for label, what in (("import", "as imported"), ("fit", "after the in-record fit")):
            e = np.array(errors[label])
            print(f"\n{fam}: mounting {what} against truth.json ({len(e)} sensors): offset error mean "
                  f"{e[:, 0].mean():.1f} mm (largest {e[:, 0].max():.1f}), rotation error mean {e[:, 1].mean():.2f} deg "
                  f"(largest {e[:, 1].max():.2f})")


def lowpass(b: Bench, names, seeds):
    """The gyro motion with its rates low-passed at 25 Hz before they are differentiated and the
    impedance's equations over the whole band (the defaults until 2026-12-24), against the
    defaults (the import's anti-alias cut-off; the equations band-limited to the motion's
    ``band_hz``), true clock; and the error of the collective's acceleration in the band the
    25 Hz filter cuts."""
    from scipy.signal import butter, sosfiltfilt

    from pilotdyn.estimation.smoother import gyro_motion

    print(_header("true clock; rates low-passed at (mean ± SD over seeds)"))
    col = COORDINATES.index("collective")
    for fam in names:
        rows, band = {}, {}
        for s in seeds:
            mech, exp, motion, _ = b.motion(b.variant(fam, s, clock=True))
            _, _, a_true, _ = b.truth_on(exp.time)
            sos = butter(4, [15.0, 25.0], btype="bandpass", fs=exp.sample_rate, output="sos")
            inner = slice(int(6 * exp.sample_rate), -int(2 * exp.sample_rate))
            for label, m in (("25 Hz, equations over the whole band (the old default)",
                              replace(gyro_motion(mech, exp, lowpass_hz=25.0), band_hz=None)),
                             (f"{0.4 * exp.sample_rate:g} Hz, equations to {motion.band_hz:.3g} Hz", motion)):
                # unweighted both: the low-pass and the band alone (the noise weighting is the `weighted` mode's)
                rows.setdefault(label, []).append(
                    100 * (_vec(identify_impedance(mech, m, weighting="none")) - b.truth) / np.abs(b.truth))
                e = sosfiltfilt(sos, m.a[:, col] - a_true[:, col])[inner]
                t = sosfiltfilt(sos, a_true[:, col])[inner]
                band.setdefault(label, []).append(np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(t**2)))
        for k, e in rows.items():
            print(_row(f"{fam}: {k}", e), flush=True)
        for k, e in band.items():
            print(f"\n{fam}, {k}: 15-25 Hz error of the collective's acceleration, {100 * np.mean(e):.1f} % "
                  "of its motion in that band (mean over seeds)")


def collective_sensor(b: Bench, seeds):
    """``realistic`` with better collective sensors (``COLLECTIVE_SENSORS``), imported as they
    are (the clock offset estimated), through the plain route."""
    print(_header("realistic, collective sensor (bits over 60°, noise °)"))
    for bits, noise in COLLECTIVE_SENSORS:
        fam = f"realistic-collective-{bits}-{noise:g}"
        errs = []
        for s in seeds:
            mech, _, motion, _ = b.motion(b.exported(fam, s))
            errs.append(b.error(mech, motion))
        label = "not quantised, no noise" if bits == 0 else f"{bits} bits, {noise:g}°"
        print(_row(label, errs), flush=True)


def xsens_rate(b: Bench, seeds):
    """``realistic`` with the Xsens output rate of ``XSENS_RATES`` (the cockpit channels on
    their 1 kHz clock as always), imported as it is, through the plain route (noise-weighted
    fit), and the unweighted fit of the same motions. table6 is simulated at 200 Hz, at 400 Hz
    for the 400 Hz export."""
    print(_header("realistic, Xsens output rate (plain route)"))
    for rate in XSENS_RATES:
        sim = b.simulated_at(max(200.0, float(rate)))
        rows = {}
        for s in seeds:
            mech, _, motion, _ = b.motion(b.exported(f"realistic-rate-{rate}", s, sim))
            rows.setdefault(f"{rate} Hz, noise-weighted (default)", []).append(b.error(mech, motion))
            lib = _vec(identify_impedance(mech, motion, weighting="none"))
            rows.setdefault(f"{rate} Hz, unweighted", []).append(100 * (lib - b.truth) / np.abs(b.truth))
        for k, e in rows.items():
            print(_row(k, e), flush=True)


def gyro_noise(b: Bench, seeds):
    """``realistic`` with better gyroscopes (``GYRO_NOISE_DPS``), imported as it is: the plain
    route (the noise-weighted fit, its coupling from the collective equation while the motion's
    collective share is at least ``COLLECTIVE_SHARE_MIN``, from both below), each fit forced,
    and the collective share."""
    from pilotdyn.estimation.impedance import COLLECTIVE_SHARE_MIN

    print(_header(f"realistic, gyroscope noise (deg/s/sqrt(Hz)); collective share; the default reads the "
                  f"coupling from the collective equation at a share >= {COLLECTIVE_SHARE_MIN:g}, from both below"))
    for dps in GYRO_NOISE_DPS:
        rows, shares = {}, []
        for s in seeds:
            mech, _, motion, _ = b.motion(b.exported(f"realistic-gyro-{dps:g}", s))
            shares.append(motion.collective_share)
            rows.setdefault("default", []).append(b.error(mech, motion))
            for label, kw in (("noise-weighted, coupling from the collective equation",
                               {"weighting": "noise", "coupling": "collective"}),
                              ("noise-weighted, coupling from both equations", {"weighting": "noise", "coupling": "both"}),
                              ("unweighted", {"weighting": "none"})):
                e = 100 * (_vec(identify_impedance(mech, motion, **kw)) - b.truth) / np.abs(b.truth)
                rows.setdefault(label, []).append(e)
        for k, e in rows.items():
            print(_row(f"{dps:g}, share {np.mean(shares):.2f}: {k}", e), flush=True)


def bound(b: Bench, names, seeds):
    """The information limit of each record on the impedance against the plain route's scatter
    (``validation.information.motion_bound``: the Cramér-Rao bound of the record's collective
    angle and grip rate with their measured error spectra, records imported as they are)."""
    from pilotdyn.io.measured import exported_truth
    from pilotdyn.validation.information import motion_bound

    from pilotdyn.simulation.sensor_errors import DEG
    from pilotdyn.validation.information import (FREE_ENTRIES, gyroscope_collective_rate_density,
                                                 records_for_standard_error)

    print("| family | entry | plain route, mean ± SD % | bound, SD % (mean over seeds) | fit SD / bound | "
          "10 records' mean at the bound: SE % | records for a 5 % SE at the bound | bound with a free coupling, "
          "SD % | fit SD / it | bound with the gyroscopes' collective rate as a third channel, SD % |"
          "\n|---|---|---|---|---|---|---|---|---|---|")
    free_index = [FREE_ENTRIES.index(e) for e in ("K[00]", "K[01]", "K[11]", "R[00]", "R[01]", "R[11]")]
    for fam in names:
        errs, bounds, free, third = [], [], [], []
        for s in seeds:
            mech, exp, motion, _ = b.motion(b.exported(fam, s))
            errs.append(b.error(mech, motion))
            q, v = exported_truth(b.sim, imperfections(fam), motion.time)
            bounds.append(motion_bound(mech, b.sim.truth.law, b.gravity, motion, q, v).percent)
            free.append(motion_bound(mech, b.sim.truth.law, b.gravity, motion, q, v,
                                     coupling="free").percent[free_index])
            dens = gyroscope_collective_rate_density(mech, [m.segment for m in exp.mounts],
                                                     imperfections(fam).gyro_noise_density_dps * DEG)
            third.append(motion_bound(mech, b.sim.truth.law, b.gravity, motion, q, v,
                                      collective_rate_density=dens if dens > 0 else None).percent)
        errs, bd, fr, th = np.array(errs), np.mean(bounds, axis=0), np.mean(free, axis=0), np.mean(third, axis=0)
        sd = errs.std(axis=0, ddof=1) if len(errs) > 1 else np.full(6, np.nan)
        for j, lab in enumerate(LABELS):
            print(f"| {fam} | {lab} | {errs[:, j].mean():+.1f} ± {sd[j]:.1f} | {bd[j]:.2f} | {sd[j] / bd[j]:.2f} | "
                  f"{bd[j] / np.sqrt(10):.2f} | {records_for_standard_error(bd[j], 5.0)} | {fr[j]:.2f} | "
                  f"{sd[j] / fr[j]:.2f} | {th[j]:.2f} |", flush=True)


def _noise_weighted_iv(mech, motion, exp, theta0, grip_snr=False, hp=0.3, passes=6, trim=1.0,
                       coupling="both"):
    """A prototype, not the library's estimator: the reduced equations' instrumental-variable fit
    (first order) with every term of each equation weighted per frequency by the inverse of its
    residual's modelled noise amplitude (the collective angle's white noise through Z_cc, the
    grip coordinate's integrated-gyroscope noise through Z_gg, each through the coupling into the
    other equation), between ``hp`` and the motion's band; with ``grip_snr`` also by the grip
    coordinate's signal-to-noise ratio (the simulated instrument's spectrum against its noise).
    ``coupling="collective"``: K and R left non-symmetric, the coupling read from the collective
    equation alone (its regressor noise, the gyroscopes', is independent of its residual's, the
    collective sensor's; in the grip equation both are the gyroscopes'). Noise densities from the
    record itself, 26-38 Hz. Returns (K00 K01 K11 R00 R01 R11)."""
    import pinocchio as pin
    from scipy.signal import welch

    from pilotdyn.estimation.impedance import (_asymmetric_design, _design, _seat_input, _simulated_instruments,
                                               _sym, reduced_forces, tangent_map)

    keep = motion.time >= motion.time[0] + trim
    n = int(keep.sum())
    rate = 1.0 / float(np.median(np.diff(motion.time)))
    q, v, a = motion.q[keep], motion.v[keep], motion.a[keep]
    f = reduced_forces(mech, q, v, a, motion.seat_acceleration[keep], progress=False)
    q0 = mech.q0()
    Nz = tangent_map(mech, q0)
    M = Nz.T @ pin.crba(mech.model, mech.model.createData(), q0) @ Nz
    asym = coupling == "collective"

    def design(z, zd):
        return _asymmetric_design(z, zd) if asym else _design(z, zd).reshape(2, -1, 18)[:, :, :8]

    def symmetric(th):
        if not asym:
            return th
        return np.r_[th[:2], th[2], th[3], th[5], th[6], th[7], th[9]]   # the coupling of equation 0

    X0 = design(q[:, _IND], v[:, _IND])
    p = X0.shape[2]
    freqs = np.fft.rfftfreq(n, 1.0 / rate)
    w = 2 * np.pi * np.maximum(freqs, 1e-6)

    def density(x):
        fw, p = welch(x - x.mean(), fs=rate, nperseg=512)
        return np.sqrt(np.mean(p[(fw > 26.0) & (fw < 38.0)]))

    s_c = density(np.asarray(exp.collective_angle, dtype=float)[keep])
    s_u = density(v[:, _IND[1]])
    edge = int(rate)

    def weights(th, zg_sim):
        K, R = _sym(th[2:5]), _sym(th[5:8])
        zcc = K[0, 0] - M[0, 0] * w**2 + 1j * w * R[0, 0]
        zgg = K[1, 1] - M[1, 1] * w**2 + 1j * w * R[1, 1]
        zcg = K[0, 1] + 1j * w * R[0, 1]
        sdg = (s_u / w) ** 2
        W = np.vstack([1 / np.sqrt(np.abs(zcc) ** 2 * s_c**2 + np.abs(zcg) ** 2 * sdg),
                       1 / np.sqrt(np.abs(zgg) ** 2 * sdg + np.abs(zcg) ** 2 * s_c**2)])
        if grip_snr and zg_sim is not None:
            p = np.convolve(np.abs(np.fft.rfft(zg_sim - zg_sim.mean())) ** 2, np.ones(15) / 15, mode="same")
            r2 = p / (n * sdg * rate / 2)
            W = W * np.sqrt(r2 / (1 + r2))[None]
        W[:, (freqs > motion.band_hz) | (freqs < hp)] = 0.0
        W /= np.sqrt(np.mean(W**2, axis=1, keepdims=True))
        return lambda X: np.fft.irfft(np.fft.rfft(X, axis=1) * W[:, :, None], n=n, axis=1)[:, edge:n - edge]

    ths, Zi = np.r_[0.0, 0.0, theta0], None
    filt = weights(ths, None)
    for _ in range(passes):
        X, y = filt(X0), filt(f.T[:, :, None])[:, :, 0]
        Z = X if Zi is None else filt(Zi)
        m = X.shape[1]
        scale = np.linalg.norm(X.reshape(2 * m, p), axis=0)
        Xs, Zs = X.reshape(2 * m, p) / scale, Z.reshape(2 * m, p) / scale
        ths = symmetric(np.linalg.solve(Zs.T @ Xs, Zs.T @ y.reshape(-1)) / scale)
        sim = _simulated_instruments(M, _sym(ths[2:5]), _sym(ths[5:8]), _seat_input(mech), motion.time,
                                     motion.seat_acceleration)
        if sim is None:
            break
        Zi = design(sim[0][keep], sim[1][keep])
        filt = weights(ths, sim[0][keep][:, 1])
    return np.r_[ths[2:5], ths[5:8]]


def weighted(b: Bench, names, seeds):
    """The prototype :func:`_noise_weighted_iv` against the library's fits (unweighted, and its
    default since 2026-12-24, noise-weighted with the coupling from the collective equation),
    true clock."""
    print(_header("true clock; impedance fit (mean ± SD over seeds)"))
    for fam in names:
        rows = {}
        for s in seeds:
            mech, exp, motion, _ = b.motion(b.variant(fam, s, clock=True))
            lib = _vec(identify_impedance(mech, motion, weighting="none"))
            rows.setdefault("the library's, unweighted", []).append(100 * (lib - b.truth) / np.abs(b.truth))
            rows.setdefault("the library's default (noise-weighted)", []).append(b.error(mech, motion))
            for label, snr, coupling in (("noise-weighted (prototype)", False, "both"),
                                         ("noise- and grip-SNR-weighted (prototype)", True, "both"),
                                         ("noise-weighted, coupling from the collective equation (prototype)", False,
                                          "collective"),
                                         ("noise- and grip-SNR-weighted, coupling from the collective equation "
                                          "(prototype)", True, "collective")):
                th = _noise_weighted_iv(mech, motion, exp, lib, grip_snr=snr, coupling=coupling)
                rows.setdefault(label, []).append(100 * (th - b.truth) / np.abs(b.truth))
        for k, e in rows.items():
            print(_row(f"{fam}: {k}", e), flush=True)


def measured(folder: Path):
    """Each entry over the seeds of bench/measured.py's records (RESULT.json of the plain route)."""
    res = sorted(folder.glob("seed*/R-plain.json"), key=lambda p: int(p.parent.name[4:]))
    truth = json.loads((folder / "exact.json").read_text())["impedance"]["imposed"]
    Kt, Rt = np.array(truth["stiffness"]), np.array(truth["damping"])
    keys = [("K", "stiffness", Kt), ("R", "damping", Rt)]
    rows = {f"{s}[{i}{j}]": [] for s, _, _ in keys for i, j in ((0, 0), (0, 1), (1, 1))}
    scale = {f"{s}[01]": [] for s, _, _ in keys}
    for path in res:
        imp = json.loads(path.read_text())["impedance"]
        for s, key, t in keys:
            v, se = np.array(imp[key]), np.array(imp[f"{key}_stderr"])
            c = np.array(imp["bias_corrected"][key]) if "bias_corrected" in imp else None
            for i, j in ((0, 0), (0, 1), (1, 1)):
                rows[f"{s}[{i}{j}]"].append((100 * (v[i, j] - t[i, j]) / abs(t[i, j]), 100 * se[i, j] / abs(t[i, j]),
                                             100 * (c[i, j] - t[i, j]) / abs(t[i, j]) if c is not None else np.nan))
            d = v[0, 1] - t[0, 1]
            scale[f"{s}[01]"].append((100 * d / np.linalg.norm(t, 2), 100 * d / np.sqrt(t[0, 0] * t[1, 1])))
    n = len(res)
    print(f"{n} records of {folder}\n")
    print("| entry | mean error % | SD over seeds % | standard error of the mean % | mean ± 1.96 SEM covers 0 "
          "| per-record 95 % intervals cover | median per-record stderr % | bias-corrected mean % |")
    print("|---|---|---|---|---|---|---|---|")
    for k, r in rows.items():
        r = np.array(r)
        e, se, c = r[:, 0], r[:, 1], r[:, 2]
        sem = e.std(ddof=1) / np.sqrt(n)
        covers = "yes" if abs(e.mean()) <= Z95 * sem else "no"
        print(f"| {k} | {e.mean():+.1f} | {e.std(ddof=1):.1f} | {sem:.1f} | {covers} "
              f"| {np.mean(np.abs(e) <= Z95 * se) * 100:.0f} % | {np.median(se):.1f} | {np.nanmean(c):+.1f} |")
    print("\nOff-diagonal error relative to the matrix's scale (mean ± standard error of the mean over seeds):\n")
    print("| entry | / its 2-norm (largest eigenvalue) | / sqrt(diagonal product) |\n|---|---|---|")
    for k, r in scale.items():
        r = np.array(r)
        sem = r.std(axis=0, ddof=1) / np.sqrt(n)
        print(f"| {k} | {r[:, 0].mean():+.2f} ± {sem[0]:.2f} % | {r[:, 1].mean():+.2f} ± {sem[1]:.2f} % |")


def cli():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("families", "oracle", "swap", "shift", "accelerometers", "lowpass",
                                    "collective-sensor", "xsens-rate", "gyro-noise", "weighted",
                                    "bound", "measured"))
    p.add_argument("folder", nargs="?", help="measured: bench/measured.py's output folder")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--families", default=None, help="comma list (default: all for families, realistic otherwise)")
    p.add_argument("--swaps", default="-,q,v,a,s,qv,qva,qvas")
    p.add_argument("-o", "--output", default="/tmp/offdiag")
    a = p.parse_args()
    if a.mode == "measured":
        return measured(Path(a.folder))
    b = Bench(Path(a.output))
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    names = (list(FAMILIES) if a.mode == "families" else ["realistic"]) if a.families in (None, "all") \
        else a.families.split(",")
    if a.mode == "families":
        families(b, names, seeds)
    elif a.mode == "oracle":
        oracle(b, names, seeds)
    elif a.mode == "swap":
        swap(b, names, seeds, a.swaps.split(","))
    elif a.mode == "accelerometers":
        accelerometers(b, names, seeds)
    elif a.mode == "lowpass":
        lowpass(b, names if a.families else ["gyro-noise", "realistic"], seeds)
    elif a.mode == "collective-sensor":
        collective_sensor(b, seeds)
    elif a.mode == "xsens-rate":
        xsens_rate(b, seeds)
    elif a.mode == "gyro-noise":
        gyro_noise(b, seeds)
    elif a.mode == "weighted":
        weighted(b, names, seeds)
    elif a.mode == "bound":
        bound(b, names, seeds)
    else:
        shift(b, names, seeds)


if __name__ == "__main__":
    cli()
