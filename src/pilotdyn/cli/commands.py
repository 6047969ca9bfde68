"""The commands of ``pilotdyn``: one function per command, ``cmd_NAME(args) -> int``.

Each receives the parsed arguments (:mod:`pilotdyn.cli.parser` defines them), refuses before
any work an output that would destroy one of its inputs (:func:`pilotdyn.io.files.check_outputs`),
calls library functions, writes its outputs atomically and returns the exit status to
:func:`pilotdyn.cli.main`.
"""

from __future__ import annotations

import contextlib
import json
import sys
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .. import __version__
from ..errors import PilotdynError

if TYPE_CHECKING:  # the commands import the library lazily (a fast --help)
    from ..estimation.reconstruction import Motion
    from ..estimation.route import Route
    from ..io.arm_model import ArmModel
    from ..model.mechanism import Mechanism
    from ..simulation.experiment import Experiment

__all__ = ["cmd_import", "cmd_export_measured", "cmd_model", "cmd_simulate", "cmd_modes", "cmd_noise_study", "cmd_reconstruct", "cmd_identify", "cmd_compare_laws", "cmd_paper", "cmd_validate", "cmd_export_osim"]


#: The sections every command's docstring shares (:func:`_command` appends them).
_COMMAND_DOC = """

Parameters
----------
args : argparse.Namespace
    The options of :func:`pilotdyn.cli.parser.build_parser`.

Returns
-------
int
    Exit status (docs/cli.md, "Exit statuses").
"""


def _command(function):
    """Mark a ``cmd_NAME(args) -> int``: its one-line docstring gets :data:`_COMMAND_DOC`."""
    function.__doc__ = function.__doc__.rstrip() + _COMMAND_DOC
    return function


def _scenario_of(args):
    """The scenario a command names: a SCENARIO file or ``--preset NAME``, exactly one."""
    from ..io.scenario import load_preset, load_scenario

    if (args.scenario is None) == (args.preset is None):
        raise PilotdynError("give either a SCENARIO file or --preset NAME")
    return load_preset(args.preset) if args.preset else load_scenario(args.scenario)


@_command
def cmd_simulate(args) -> int:
    """``pilotdyn simulate``: run a scenario's virtual test and write its experiment file (docs/scenario.md, docs/experiment-file.md)."""
    from ..io.hdf5 import write_experiment
    from ..model.dynamics import gravity_on
    from ..simulation.measurement import apply_measurement_noise
    from ..simulation.run import run_scenario

    from ..io.files import atomic_paths, check_outputs
    from ..simulation.noise import NoiseSpec

    check_outputs({"-o": args.output, "--plot": args.plot}, inputs=[args.scenario])
    scenario = _scenario_of(args)
    noise = scenario.test.noise
    level = noise.level if args.noise is None else args.noise
    seed = noise.seed if args.noise_seed is None else args.noise_seed
    channels = noise.channels if args.noise_channels is None else args.noise_channels
    NoiseSpec(epsilon=level, cutoff_hz=noise.cutoff, seed=seed)  # checked before the run
    exact = run_scenario(scenario, progress=None, noise_level="none")
    exp = apply_measurement_noise(exact, level, seed, noise.cutoff, channels)
    with atomic_paths([args.output] + ([args.plot] if args.plot else [])) as staged:
        write_experiment(staged[0], exp)
        if args.plot:
            from ..report.plots import plot_sensor_positions

            plot_sensor_positions(exact, exp, staged[1])
    t = exp.truth
    print(f"{args.output}: {exp.time.size} samples at {exp.sample_rate:g} Hz, "
          f"law {t.law.kind}, gravity {'on' if gravity_on(scenario.test.gravity) else 'off'}, "
          f"largest closure violation {t.closure_violation[0]:.1e} m / {t.closure_violation[1]:.1e} rad")
    return 0


@_command
def cmd_modes(args) -> int:
    """``pilotdyn modes``: modes of the mechanism linearised about its initial configuration (docs/mechanism.md)."""
    from ..model.dynamics import gravity_on
    from ..model.linearization import linearize
    from ..model.mechanism import COORDINATES

    scenario = _scenario_of(args)
    test = scenario.test
    mech = scenario.model.build_mechanism()
    lin = linearize(mech, test.law, test.gravity)
    poles = np.linalg.eigvals(lin.A)
    print(f"{scenario.source}: law {test.law.kind}, gravity {'on' if gravity_on(test.gravity) else 'off'}, "
          f"linearised about the initial configuration, independent coordinates "
          f"{', '.join(COORDINATES[i] for i in lin.independent)}")
    print(f"{'mode':<6}{'natural, Hz':>12}{'damping':>10}   poles, 1/s")
    for k, m in enumerate(lin.modes(), 1):
        wn = 2 * np.pi * m.frequency_hz
        mine = [s for s in poles if s.imag >= -1e-9 and abs(abs(s) - wn) <= 1e-9 * max(wn, 1.0)]
        if m.damping_ratio >= 1.0 and len(mine) == 1:
            label = f"{mine[0].real:.4g} (real)"
        else:
            label = ", ".join(f"{s.real:.4g}{s.imag:+.4g}j" for s in mine)
        print(f"{k:<6}{m.frequency_hz:>12.3f}{m.damping_ratio:>10.3f}   {label}")
    return 0


@_command
def cmd_noise_study(args) -> int:
    """``pilotdyn noise-study``: ID and ID+KIN over noise draws of a scenario (docs/noise-study.md)."""
    from ..io.files import write_json
    from ..model.laws import LAW_KINDS
    from ..studies.noise_study import format_noise_table, run_noise_study

    from ..io.files import atomic_paths, check_outputs

    if args.law is not None and args.law not in LAW_KINDS:
        raise PilotdynError(f"--law must be one of {', '.join(LAW_KINDS)}, got {args.law!r}")
    if args.seeds < 1:
        raise PilotdynError(f"--seeds must be at least 1, got {args.seeds}")
    check_outputs({"--json": args.json, "--plot": args.plot}, inputs=[args.scenario])
    scenario = _scenario_of(args)
    source = args.preset or args.scenario
    args.law = _study_law(args.law, scenario, source)
    study = run_noise_study(args.level, seeds=args.seeds, duration=args.duration, law=args.law,
                            preset=scenario, name=scenario.name, channels=args.channels,
                            rate_crossover_hz=args.rate_integration,
                            title=f"Noisy study: {source}, law {args.law}, noise {args.level} on "
                                  f"{args.channels} channels")
    text = format_noise_table(study)
    outputs = [p for p in (args.plot, args.json) if p]
    with atomic_paths(outputs) as staged:
        staged = iter(staged)
        if args.plot:
            from ..report.plots import plot_noise_study

            plot_noise_study(study, next(staged))
        if args.json:
            write_json(next(staged), study.to_dict())
    print(text)
    return 0


def _study_law(law, scenario, source) -> str:
    """The law a noisy study identifies: ``--law``, or ``lvi-bias`` for a scenario whose imposed
    law is isotropic (LVI); refused before any run when the law cannot be compared with the
    imposed one (the study reports errors against it)."""
    from ..model.laws import parameter_layout

    imposed = scenario.test.law.kind
    if law is None:
        if imposed.startswith("lvo"):
            raise PilotdynError(f"{source}: the imposed law is {imposed}: give --law lvo or lvo-bias "
                                f"(the default lvi-bias cannot be compared with an orthotropic law)")
        law = "lvi-bias"
    params, _ = parameter_layout(law)
    missing = [p.label for p in params if p.name != "m0" and scenario.test.law.parameter_value(p) is None]
    if missing:
        raise PilotdynError(f"{source}: law {law} cannot be compared with the imposed {imposed} "
                            f"({', '.join(missing)} have no single imposed value); give --law "
                            f"{imposed.split('-')[0]} or {imposed.split('-')[0]}-bias")
    return law


def _load_experiment_and_mechanism(path, model=None, model_map=None):
    """The record, its arm model (the file's scenario or ``--model``) and the gravity to use.

    Returns ``(experiment, arm_model, mechanism, gravity)``. Gravity as the file declares it:
    its root attribute ``gravity``, else its scenario attribute's; only a file that says
    neither takes the model's (with a note). Never the truth group's: a truth value must not
    change an estimate. The reader's notes (an interchange file, an ignored group) are printed
    on standard error.
    """
    from ..io.arm_model import arm_model_of_experiment, load_arm_model, with_mounts
    from ..io.hdf5 import read_experiment

    if model_map is not None and model is None:
        raise PilotdynError("--model-map goes with --model ARM.osim")
    exp = read_experiment(path)
    for note in exp.notes:
        print(f"pilotdyn: note: {note}", file=sys.stderr)
    own = None
    if model is None or exp.gravity is None:
        try:
            own = arm_model_of_experiment(exp, path)
        except PilotdynError:
            if model is None:
                raise
    arm = load_arm_model(model, model_map) if model is not None else own
    exp = with_mounts(exp, arm, path)
    if exp.gravity is not None:
        gravity = np.asarray(exp.gravity, dtype=float)
    elif own is not None:
        gravity = np.asarray(own.gravity, dtype=float)
    elif arm.gravity is not None:
        gravity = np.asarray(arm.gravity, dtype=float)
        print(f"pilotdyn: note: {path}: no 'gravity' attribute: the model's gravity "
              f"({', '.join(f'{g:g}' for g in gravity)}) m/s^2 is used", file=sys.stderr)
    else:
        raise PilotdynError(f"{path}: the gravity is unknown (no root attribute 'gravity', no scenario, and "
                            "the model does not say); add the attribute 'gravity' (m/s^2, world)")
    return exp, arm, arm.mechanism, gravity


#: rad, RMS orientation residual of a reconstruction above which the record is called
#: inconsistent with the mechanism (an MTx's fused orientation is off by about 1 deg RMS).
INCONSISTENT_ORIENTATION_RAD = 0.05


def _warn_inconsistent(motion) -> None:
    """Say so on standard error when the sensors' orientations cannot be those of the mechanism."""
    ori = motion.fit_rms.get("orientation")
    if ori is not None and ori > INCONSISTENT_ORIENTATION_RAD:
        print(f"warning: the sensor orientations miss the mechanism's by {np.degrees(ori):.2g} deg RMS "
              f"after the kinematic inversion (an MTx is off by about 1 deg): a sensor mounting far from "
              f"the file's (import with alignment.mounting = 'static' or 'kinematic'), a sensor on the "
              f"wrong segment or a clock offset between the files is the likely cause", file=sys.stderr)


def _excitation_band(exp):
    """Hz, the seat excitation's band a simulated file's scenario declares, else None."""
    import tomllib

    if exp.source == "xsens":
        return None
    try:
        band = tomllib.loads(exp.scenario).get("excitation", {}).get("band", (0.2, 10.0))
        lo, hi = (float(b) for b in band)
    except (tomllib.TOMLDecodeError, AttributeError, TypeError, ValueError):
        return None
    return (lo, hi) if 0 < lo < hi else None


MOTION_ROUTES = ("kinematic", "gyro", "direct", "truth")
_RECONSTRUCTION_OPTIONS = (("w_position", "--w-position"), ("w_orientation", "--w-orientation"),
                           ("w_collective", "--w-collective"), ("noise_weights", "--noise-weights"),
                           ("rate_integration", "--rate-integration"), ("accelerations", "--accelerations"))


def _motion_file(args):
    """The MOTION.h5 given to ``--motion`` (``pilotdyn reconstruct`` wrote it), or None for a route."""
    motion = getattr(args, "motion", None)
    return motion if motion is not None and motion not in MOTION_ROUTES else None


def _inputs(args) -> list:
    """The command's input files: the experiment, the arm model and its map, a MOTION.h5."""
    return [args.experiment, args.model, args.model_map] + ([_motion_file(args)] if _motion_file(args) else [])


def _route(args, exp, law=None, method=None):
    """The route of the plain command (:func:`pilotdyn.estimation.route.choose_route`), the
    options given overriding its choices (``method``: the estimator asked for, if any)."""
    from ..estimation.route import choose_route

    band = _excitation_band(exp)
    # a MOTION.h5 replaces the route's motion only: the rest of the route is the plain command's
    motion = None if _motion_file(args) else args.motion
    return choose_route(exp, law, excitation_band=band, motion=motion, method=method,
                        noise_weights=args.noise_weights, rate_crossover_hz=args.rate_integration,
                        accelerations=getattr(args, "accelerations", None))


def _weight_overrides(args) -> dict:
    """The ``K_c`` groups given by ``--w-position``, ``--w-orientation``, ``--w-collective``."""
    return {k: v for k, v in (("position", args.w_position), ("orientation", args.w_orientation),
                              ("collective", args.w_collective)) if v is not None}


def _motion(args, exp, mech, gravity, route, path):
    """The route's motion, or the MOTION.h5 given to ``--motion`` (checked against the
    experiment file ``path``)."""
    from ..estimation.route import route_motion

    motion_file = _motion_file(args)
    if motion_file is not None:
        from ..io.hdf5 import read_motion

        given = [flag for key, flag in _RECONSTRUCTION_OPTIONS if getattr(args, key, None) is not None]
        if given:
            raise PilotdynError(f"{given[0]} sets how a motion is reconstructed; --motion {motion_file} "
                                f"is already reconstructed (give the options to pilotdyn reconstruct)")
        return read_motion(motion_file, exp, path)
    motion = route_motion(mech, exp, route, gravity, _weight_overrides(args))
    if route.motion == "kinematic":
        _warn_inconsistent(motion)
    return motion


class _Record(NamedTuple):
    """One experiment file made ready for an estimate: read, its arm model built, its route
    chosen and its joint motion reconstructed (:func:`_reconstructed`)."""

    path: str
    experiment: Experiment
    arm: ArmModel
    mechanism: Mechanism
    gravity: np.ndarray             # (3,), m/s^2, world: as the file declares it
    route: Route
    motion: Motion


def _reconstructed(args, path, law=None, method=None, label: str | None = ""):
    """The steps every estimating command starts with, on the experiment file ``path``.

    Read the record and its arm model (:func:`_load_experiment_and_mechanism`), choose the
    route for the law ``law`` and the estimator ``method`` (:func:`_route`), print it after
    ``label`` (None: not printed) and reconstruct the joint motion, or read the MOTION.h5
    given to ``--motion`` (:func:`_motion`).

    Returns
    -------
    _Record
    """
    exp, arm, mech, gravity = _load_experiment_and_mechanism(path, args.model, args.model_map)
    route = _route(args, exp, law, method)
    if label is not None:
        print(label + route.text(), flush=True)
    return _Record(path, exp, arm, mech, gravity, route, _motion(args, exp, mech, gravity, route, path))


def _print_parameters(parameters: list) -> None:
    """The parameters of a RESULT.json: value ± standard error, error against the imposed law, flags."""
    for p in parameters:
        err = p.get("error_percent")
        se = "undetermined" if p["stderr"] is None else f"{p['stderr']:.2g}"
        print(f"  {p['joint']:<9}{p['name']:<6}{p['coordinate']:<4}{p['value']:>12.5g} ± {se:<10}"
              + (f" ({err:+.3f} %)" if err is not None else "")
              + (f" bias-corrected {p['bias_corrected']:.5g}" if "bias_corrected" in p else "")
              + (" " + ",".join(p["flags"]) if p["flags"] else ""))


@_command
def cmd_reconstruct(args) -> int:
    """``pilotdyn reconstruct``: the joint motion of an experiment, written as MOTION.h5 (docs/motion-file.md)."""
    from ..io.files import check_outputs
    from ..io.hdf5 import write_motion

    check_outputs({"-o": args.output}, inputs=_inputs(args))
    rec = _reconstructed(args, args.experiment)
    motion = rec.motion
    write_motion(args.output, motion, args.experiment,
                 attrs={"route": json.dumps(rec.route.to_dict()),
                        "model_coordinates": list(rec.mechanism.coordinate_names),
                        "model": json.dumps(rec.arm.record)})
    from ..estimation.reconstruction import IMUS

    # the accelerometers' mounting fit (estimation/smoother.py) reports how far it moved each sensor
    moved = {}
    for name in IMUS:
        for what, unit in (("offset", "mm"), ("rotation", "deg")):
            key = f"{what}_change_{name}_{unit}"
            if key in motion.fit_rms:
                moved[key] = f"{name} {what} by {motion.fit_rms[key]:.3g} {unit}"
    print(f"{args.output}: motion ({motion.source}) of {motion.time.size} samples; fit RMS "
          + ", ".join(f"{k} {v:.1e}" for k, v in motion.fit_rms.items() if k not in moved)
          + ("; the accelerometers' mounting fit moved " + ", ".join(moved.values()) if moved else ""))
    return 0


#: noise draws of ``identify`` on an imported record (``--noise-draws``)
NOISE_DRAWS = 10


def _identify_records(args) -> int:
    """Several records: one law, k and r shared, each record's preload its own (issue 15)."""
    from ..estimation.records import identify_records
    from ..io.files import check_outputs, write_json

    if args.method not in (None, "impedance-stack"):
        raise PilotdynError(f"several records are combined by --method impedance-stack, not {args.method!r}")
    if args.law == "auto" or args.laws:
        raise PilotdynError("--law auto compares laws on one record; with several, give the law "
                            "(pilotdyn compare-laws ranks laws on several records)")
    if _motion_file(args):
        raise PilotdynError("--motion MOTION.h5 names one record's motion; with several records leave it out")
    if getattr(args, "geometry_uncertainty", None) is not None:
        raise PilotdynError("--geometry-uncertainty is propagated on one record; with several it is not built yet")
    paths = list(args.experiment)
    check_outputs({"-o": args.output}, inputs=paths + [args.model, args.model_map])
    inertia = _inertia_prior(args)                          # the options checked before any work
    recs = []
    for path in paths:
        # the route chooses each record's motion; the estimator is the stack's (method None)
        recs.append(_reconstructed(args, path, args.law, label=f"{path}: "))
        if not np.allclose(recs[-1].gravity, recs[0].gravity):
            raise PilotdynError(f"{path}: gravity differs from the first record's")
    gravity = recs[0].gravity
    mechs = [rec.mechanism for rec in recs]
    seats = [rec.experiment.seat_position if rec.motion.time.size == rec.experiment.time.size else None
             for rec in recs]
    res = identify_records(mechs, [rec.motion for rec in recs], args.law, gravity, inertia=inertia,
                           seat_positions=seats if all(p is not None for p in seats) else None,
                           cocontraction=args.cocontraction)
    if res.inertia is not None and not all(_exact_motion(rec) for rec in recs):
        # as for one record: the chain bootstrap, which alone measures a reconstructed motion's
        # error of the inertial combinations, does not run on a stack, so none is determined
        from dataclasses import replace

        res = replace(res, inertia=res.inertia.chain_unmeasured())
    res, body = _records_body_uncertainty(res, mechs, recs, args, gravity, seats)
    imposed = [rec.experiment.truth.law if rec.experiment.truth is not None else None for rec in recs]
    truth = imposed if all(law is not None for law in imposed) else None
    out = res.to_dict(paths, truth, mechs, gravity)
    if body is not None:
        out["body_uncertainty"] = body.to_dict([p.label for p in res.parameters])
    out["provenance"] = {"experiments": [_provenance(args, p)["experiment"] for p in paths],
                         **{k: v for k, v in _provenance(args, paths[0]).items() if k != "experiment"}}
    write_json(args.output, out)
    print(f"{args.output}: law {args.law} from {len(paths)} records (method {res.method}, k and r shared, "
          f"each record's preload its own), condition number {res.identifiability.condition_number:.3g}, "
          f"reduced chi-square {res.reduced_chi2:.3g}")
    _print_parameters(out["parameters"])
    if res.cocontraction is not None:
        for label, v, e in zip(out["cocontraction"]["labels"], *res.cocontraction):
            print(f"  {label:<26}{v:>10.4g} ± " + (f"{e:.2g} N m" if np.isfinite(e) else "undetermined"))
    c = out["consistency_test"]
    if c["reduced_chi2_threshold"] is not None:
        print(f"  records {'consistent' if out['records_consistent'] else 'INCONSISTENT'} with one law: reduced "
              f"chi-square {res.reduced_chi2:.3g} against {c['reduced_chi2_threshold']:.3g} ({c['dof']} dof, "
              f"false-alarm probability {c['alpha']})")
    print(res.identifiability.summary())
    if res.inertia is not None:
        print(res.inertia.combinations.summary())
    print(f"  assumption: {out['preload_assumption']}")
    return 0


def _records_body_uncertainty(res, mechs, recs, args, gravity, seats):
    """The body model's part of a several-record result's standard errors (issue 11, item 3).

    With the inertia held nominal (``--inertia nominal``, the default) the stack is re-run with
    every record's mechanism carrying the same perturbed body, each of the ten inertial
    quantities moved by ±5 % in turn (central differences,
    :func:`~pilotdyn.estimation.body_uncertainty.body_sensitivity`); the part is added in
    quadrature (``stderr_fit``, ``stderr_model``) and ``model_sensitive`` flags the parameters
    it dominates beyond 2 % of the value, as on one record. With ``--inertia estimate`` the
    law's standard error is already the marginal posterior one, and with
    ``--body-uncertainty none`` nothing is propagated: ``(res, None)``.
    """
    from dataclasses import replace

    from ..estimation.body_uncertainty import DEFAULT_BODY_UNCERTAINTY, MODEL_SENSITIVE, body_sensitivity
    from ..estimation.records import identify_records

    if res.inertia is not None or args.body_uncertainty == "none":
        return res, None
    fraction = DEFAULT_BODY_UNCERTAINTY if args.body_uncertainty is None else float(args.body_uncertainty)
    motions = [rec.motion for rec in recs]
    seat = seats if all(p is not None for p in seats) else None

    def estimate(mechanisms):
        return identify_records(mechanisms, motions, args.law, gravity, seat_positions=seat,
                                cocontraction=args.cocontraction).values

    sens = body_sensitivity(estimate, mechs, fraction)
    model = sens.stderr
    fit = res.stderr
    total = np.sqrt(fit**2 + model**2)
    flags = tuple(tuple(f) + (("model_sensitive",) if model[i] > fit[i]
                              and 1.96 * model[i] > MODEL_SENSITIVE * abs(res.values[i]) else ())
                  for i, f in enumerate(res.flags))
    return replace(res, stderr=total, flags=flags, stderr_parts={"fit": fit, "model": model}), sens


def _inertia_prior(args):
    """``--inertia estimate``: the prior relative standard deviation of each inertial factor
    (``--body-uncertainty``, default 0.10, and ``--collective-uncertainty``); None with
    ``--inertia nominal``."""
    from ..estimation.body_uncertainty import DEFAULT_BODY_UNCERTAINTY
    from ..estimation.inertia import prior_stderr

    if getattr(args, "inertia", "nominal") != "estimate":
        if getattr(args, "collective_uncertainty", None) is not None:
            raise PilotdynError("--collective-uncertainty is the prior of --inertia estimate")
        return None
    if args.body_uncertainty == "none":
        raise PilotdynError("--inertia estimate regularises the inertial corrections by --body-uncertainty: "
                            "give a FRACTION (default 0.10), not none")
    body = DEFAULT_BODY_UNCERTAINTY if args.body_uncertainty is None else float(args.body_uncertainty)
    if body <= 0.0:
        raise PilotdynError("--inertia estimate needs a positive --body-uncertainty (the prior's spread), not 0")
    return prior_stderr(body, args.collective_uncertainty)


@_command
def cmd_design(args) -> int:
    """``pilotdyn design``: D-optimal records for a law, before any test (docs/identifiability.md)."""
    from pathlib import Path

    from ..studies.design import design_records, write_design

    out = Path(args.output)
    if out.exists() and (any(out.glob("record-*.toml")) or (out / "design.json").exists()):
        raise PilotdynError(f"{out} already holds a design: pilotdyn design does not overwrite; choose another -o folder")
    scenario = _scenario_of(args)
    rig = None
    if args.impedance_requirements:
        from ..io.measured import load_imperfections

        rig = load_imperfections(args.imperfections)            # checked before any work
    d = design_records(scenario, args.law, args.records, level=args.noise, seed=args.seed, progress=None,
                       place_pilot_check=not args.no_placement)
    requirements = None
    if args.sensor_requirements:
        from ..studies.sensor_requirements import sensor_requirements

        requirements = sensor_requirements(scenario, args.law, duration=args.sensor_requirements)
    impedance = None
    if rig is not None:
        from ..studies.impedance_requirements import impedance_requirements

        impedance = impedance_requirements(scenario, args.law, rig,
                                           seeds=args.impedance_requirements, amplitudes=args.impedance_amplitudes)
    files = write_design(d, scenario, args.output, args.law, requirements, impedance)
    print(f"{args.output}: {len(d.chosen)} records chosen by the {d.criterion} criterion "
          f"(noise {args.noise} on every channel, law {args.law}): " + ", ".join(p.name for p in files))
    from ..studies.design import excitation_label

    for i, (c, e) in enumerate(zip(d.chosen, d.excitations), 1):
        print(f"  record-{i}: lever elevation {np.rad2deg(c.elevation):5.1f} deg, hinge "
              f"({c.hinge[0]:+.3f}, {c.hinge[1]:+.3f}, {c.hinge[2]:+.3f}) m, elbow flexion {c.elbow_deg:.0f} deg, "
              f"excitation {excitation_label(*e)}")
    print(f"  {'parameter':<14}{'prior':>9}{'pred. se %':>12}{'one record %':>14}")
    for j, p in enumerate(d.parameters):
        one = d.single_record_stderr[j] / d.prior[j]
        flag = "  UNDETERMINABLE" if p.label in d.suggestions else ""
        print(f"  {p.label:<14}{d.prior[j]:>9.4g}{100 * d.predicted_stderr[j] / d.prior[j]:>12.2f}"
              f"{(100 * one if np.isfinite(one) else float('inf')):>14.3g}{flag}")
    for label, sug in d.suggestions.items():
        o = sug["one_more_record"]
        longer = sug.get("duration_factor_for_threshold")
        print(f"  {label}: predicted {100 * sug['predicted_relative_stderr']:.1f} %; one more record at "
              f"{o['elevation_deg']:.0f} deg, hinge {np.round(o['hinge'], 3).tolist()}, excitation {o['excitation']} "
              f"would give {100 * o['predicted_relative_stderr']:.1f} %"
              + (f"; or records {longer:.1f}x longer" if longer else ""))
    if requirements is not None:
        print("\n".join(requirements.lines()))
    if impedance is not None:
        print("\n".join(impedance.lines()))
    return 0


@_command
def cmd_identify(args) -> int:
    """``pilotdyn identify``: a joint law by the power balance, written as RESULT.json (docs/identification.md)."""
    from ..estimation.identification import METHODS
    from ..io.files import check_outputs, write_json

    if len(args.experiment) > 1 or args.method == "impedance-stack":
        return _identify_records(args)
    if getattr(args, "cocontraction", "none") != "none":
        raise PilotdynError("--cocontraction common combines several records (one record's co-contraction cannot "
                            "be told from its stiffness); give several experiment files")
    args.experiment = args.experiment[0]
    if args.method is not None and args.method not in METHODS:
        raise PilotdynError(f"--method {args.method!r} is not one of {', '.join(METHODS)}")
    check_outputs({"-o": args.output}, inputs=_inputs(args))
    inertia = _inertia_prior(args)                          # the options checked before any work
    law, comparison = _chosen_law(args)
    rec = _reconstructed(args, args.experiment, law, args.method)
    result = METHODS[rec.route.method](rec.mechanism, rec.motion, law, rec.gravity, inertia=inertia)
    result, uncertainty = _with_uncertainties(args, rec, law, result, inertia)
    out = _result_json(args, rec, result, uncertainty, comparison)
    write_json(args.output, out)
    _print_result(args.output, out, result, comparison)
    return 0


def _result_json(args, rec: _Record, result, uncertainty: dict, comparison) -> dict:
    """RESULT.json (docs/identification.md): the law with its errors against the imposed one, the
    uncertainty sections, the arm's impedance, the route, provenance, model and gravity."""
    mech, gravity = rec.mechanism, rec.gravity
    imposed = rec.experiment.truth.law if rec.experiment.truth is not None else None
    uncertainty = dict(uncertainty)
    boot = uncertainty.pop("chain_bootstrap", None)       # a Bootstrap (estimation/bootstrap.py)
    out = {**result.to_dict(imposed), **uncertainty}
    # the arm's 2x2 impedance on its independent coordinates, estimated directly (issue 15), with
    # the body model's part of its errors
    inertia = _inertia_prior(args)
    out["impedance"] = _impedance_entry(mech, rec.motion, imposed, gravity, result.law,
                                        inertia if inertia is not None else args.body_uncertainty,
                                        _impedance_fit(args, rec.motion))
    if boot is not None:
        from ..estimation.bootstrap import impedance_with_chain

        out["chain_bootstrap"] = boot.to_dict([prm.label for prm in result.law.parameters])
        for p, b in zip(out["parameters"], boot.bias):
            p["bias_corrected"] = p["value"] - float(b)
        out["impedance"] = impedance_with_chain(out["impedance"], boot)
    out["route"] = rec.route.to_dict()
    out["provenance"] = _provenance(args, args.experiment)
    _name_model_coordinates(out, mech)
    out["model"] = rec.arm.record
    out["gravity"] = [float(g) for g in gravity]
    if comparison is not None:
        out["law_comparison"] = comparison.to_dict()
    return out


def _print_result(path, out: dict, result, comparison) -> None:
    """The screen summary of ``identify``: law, parameters, dissipated power, identifiability,
    impedance."""
    from ..estimation.impedance import format_impedance

    if comparison is not None:
        print(f"--law auto: {comparison.summary}")
    print(f"{path}: law {out['law']}, condition number {out['condition_number']:.2e}")
    _print_parameters(out["parameters"])
    dp = out.get("damping_power")
    if dp is not None:
        err = dp.get("error_percent")
        print(f"  power dissipated by the dampings along the record: {dp['value']:.5g} ± {dp['stderr']:.2g} W"
              + (f" ({err:+.3f} %)" if err is not None else ""))
    if result.identifiability is not None:
        print(result.identifiability.summary())
    if result.inertia is not None:
        print(result.inertia.combinations.summary())
    print(format_impedance(out["impedance"]))


def _chosen_law(args):
    """``(law, comparison)``: ``--law``, or with ``--law auto`` the winner of the law comparison
    on the experiment (:func:`_comparison`) and that comparison; ``comparison`` None otherwise."""
    if args.law != "auto":
        if args.laws:
            raise PilotdynError("--laws lists the candidates of --law auto")
        return args.law, None
    comparison = _comparison(args, [args.experiment])
    if comparison.winner is None:
        raise PilotdynError(f"--law auto: {comparison.summary} (pilotdyn compare-laws writes the details)")
    return comparison.winner, comparison


def _with_uncertainties(args, rec: _Record, law: str, result, inertia=None):
    """The parts of the standard errors beyond the fit's, and their RESULT.json sections.

    An imported record's alignment estimates (mounting, clock offset, gyroscope bias) and its
    sensor noise are in the motion: first-order propagation by re-running motion and fit
    (estimation/uncertainty.py, docs/measured.md; not with a MOTION.h5, which has no route to
    re-run); then the body model's part (:func:`_body_uncertainty`), unless the inertia was
    estimated with the law (``inertia``, the prior of :func:`_inertia_prior`: its posterior
    already holds it).

    Returns
    -------
    result : IdentificationResult
        With the parts propagated.
    sections : dict
        ``body_uncertainty`` and, when propagated, ``alignment_uncertainty`` and
        ``noise_uncertainty``.
    """
    exp, mech, gravity, route = rec.experiment, rec.mechanism, rec.gravity, rec.route
    overrides = _weight_overrides(args)
    propagation = noise_spread = None
    rest = (exp.alignment or {}).get("noise_at_rest")
    draws = args.noise_draws if args.noise_draws is not None else (NOISE_DRAWS if rest else 0)
    if _motion_file(args) is not None:
        draws = 0
    elif exp.alignment and not args.no_alignment_uncertainty:
        from ..estimation.uncertainty import DOMINATED, propagate_alignment

        propagation = propagate_alignment(mech, exp, route, law, gravity, overrides, inertia=inertia)
        result = result.with_propagated("alignment", propagation.stderr, DOMINATED)
    if draws:
        if not rest:
            raise PilotdynError(f"--noise-draws: {args.experiment} records no noise at rest (attribute "
                                f"'alignment', written by pilotdyn import)")
        if draws < 2:
            raise PilotdynError(f"--noise-draws {draws}: at least 2 draws (or 0 for none)")
        from ..estimation.uncertainty import DOMINATED, propagate_noise

        noise_spread = propagate_noise(mech, exp, route, law, gravity, draws, overrides, inertia=inertia)
        result = result.with_propagated("noise", noise_spread.stderr, DOMINATED)
    boot = _chain_bootstrap(args, rec, result, overrides, inertia)
    if boot is not None:
        from ..estimation.bootstrap import with_chain
        from ..estimation.uncertainty import DOMINATED

        result = with_chain(result, boot, DOMINATED)
    elif result.inertia is not None and not _exact_motion(rec):
        # a reconstructed motion's error dominates the inertial combinations and only the chain
        # bootstrap measures it (estimation/inertia.py): without it none is determined
        from dataclasses import replace

        result = replace(result, inertia=result.inertia.chain_unmeasured())
    if inertia is not None:
        sections = {"body_uncertainty": {
            "fraction": float(inertia[0]), "collective": float(inertia[-1]),
            "propagation": "the prior of --inertia estimate: the law's stderr is its marginal posterior one "
                           "(stderr_model its share)"}}
    else:
        result, body = _body_uncertainty(result, mech, rec.motion, law, gravity, route.method,
                                         args.body_uncertainty)
        sections = {"body_uncertainty": (body.to_dict([prm.label for prm in result.law.parameters])
                                         if body is not None else {"fraction": None})}
    if propagation is not None:
        sections["alignment_uncertainty"] = {
            "method": "first-order, central differences at +-1 sigma of each input; "
                      "stderr = sqrt(stderr_fit^2 + stderr_alignment^2 + stderr_noise^2)",
            "inputs": [{"name": i.name, "sigma": i.sigma, "unit": i.unit} for i in propagation.inputs],
            "stderr_by_input_group": {g: v.tolist() for g, v in propagation.by_group().items()}}
    if noise_spread is not None:
        sections["noise_uncertainty"] = {
            "method": f"spread of the estimates over {draws} records with one more draw of the sensors' "
                      f"white noise at rest (gyroscopes, collective)", "draws": draws}
    result, sections["geometry_uncertainty"] = _geometry_uncertainty(args, rec, law, result, inertia, overrides)
    if boot is not None:
        sections["chain_bootstrap"] = boot
    return result, sections


def _exact_motion(rec: _Record) -> bool:
    """Whether the record's motion is exact: the simulation's own (``--motion truth``) or the
    kinematic reconstruction of a noise-free simulated file. Only then does ``--inertia
    estimate``'s posterior alone describe the inertial combinations: any motion error of a
    few per cent, which it does not see, moves them by many of its standard errors
    (docs/model-error.md)."""
    exp, source = rec.experiment, rec.motion.source
    if source == "truth":
        return True
    noise = exp.noise if isinstance(exp.noise, dict) else {}
    noise_free = exp.source != "xsens" and exp.truth is not None and bool(noise) \
        and not float(noise.get("epsilon", 0.0) or 0.0)
    return noise_free and source.startswith("kinematic")


def _chain_bootstrap(args, rec: _Record, result, overrides, inertia=None):
    """The chain's own error (the motion reconstruction's bias above all) on an imported record:
    a parametric bootstrap through simulation, export, import and identification
    (estimation/bootstrap.py, docs/measured.md); None when off (``--bootstrap 0``, a simulated
    file, a MOTION.h5)."""
    exp = rec.experiment
    imported = exp.source == "xsens" and bool(exp.alignment) and _motion_file(args) is None
    draws = args.bootstrap
    if draws is None:
        from ..estimation.bootstrap import BOOTSTRAP_DRAWS

        draws = BOOTSTRAP_DRAWS if imported else 0
    if not draws:
        return None
    if not imported:
        raise PilotdynError(f"--bootstrap: {args.experiment} is not an imported record (pilotdyn import), "
                            f"or a MOTION.h5 was given: there is no chain to re-run")
    if draws < 2:
        raise PilotdynError(f"--bootstrap {draws}: at least 2 draws (or 0 for none)")
    from ..estimation.bootstrap import chain_bootstrap, declared_imperfections
    from ..estimation.impedance import identify_impedance

    if not declared_imperfections(exp)[1]:
        print(f"pilotdyn: note: {args.experiment} declares no sensor model (metadata [sensor_model]): "
              f"the chain bootstrap takes the MTx's (simulation/sensor_errors.py REALISTIC)", file=sys.stderr)
    fit = _impedance_fit(args, rec.motion)
    return chain_bootstrap(exp, result, rec.route, rec.gravity, draws, overrides,
                           impedance=identify_impedance(rec.mechanism, rec.motion, **fit),
                           inertia=inertia, impedance_fit=fit)


def _impedance_fit(args, motion) -> dict:
    """``--impedance-weighting`` resolved on the record's motion: ``{"weighting": "noise" or
    "none", "coupling": "collective" or "both"}`` (``auto``: the motion's defaults,
    :func:`pilotdyn.estimation.impedance.default_weighting` and ``default_coupling``), so that
    every fit of the record's impedance (the body model's part, the chain bootstrap's draws) is
    the same estimator."""
    from ..estimation.impedance import default_coupling, default_weighting

    chosen = getattr(args, "impedance_weighting", "auto")
    return {"weighting": default_weighting(motion) if chosen == "auto" else chosen,
            "coupling": default_coupling(motion)}


def _geometry_uncertainty(args, rec: _Record, law: str, result, inertia, overrides):
    """``--geometry-uncertainty``: the shoulder centre's and the grip point's part of every
    standard error (the motion reconstructed again with each moved model,
    :func:`pilotdyn.estimation.body_uncertainty.geometry_sensitivity`), and RESULT.json's
    ``geometry_uncertainty`` (``{"sigma_m": None}`` when not asked)."""
    from ..estimation.identification import METHODS

    if args.geometry_uncertainty is None:
        return result, {"sigma_m": None}
    if _motion_file(args) is not None:
        raise PilotdynError("--geometry-uncertainty reconstructs the motion again with the moved model; "
                            "it cannot with --motion MOTION.h5 (leave one out)")
    from ..estimation.body_uncertainty import geometry_sensitivity
    from ..estimation.route import route_motion

    def estimate(m):
        moved = route_motion(m, rec.experiment, rec.route, rec.gravity, overrides)
        return METHODS[rec.route.method](m, moved, law, rec.gravity, inertia=inertia).law.values

    geometry = geometry_sensitivity(estimate, rec.mechanism, *args.geometry_uncertainty)
    result = result.with_propagated("geometry", geometry.stderr)
    return result, geometry.to_dict([prm.label for prm in result.law.parameters])


def _impedance_entry(mech, motion, imposed, gravity, law, prior, fit=None) -> dict:
    """RESULT.json's ``impedance`` (``fit``: the keywords ``weighting`` and ``coupling`` of
    ``identify_impedance``, None for the motion's defaults), with the body model's part of its standard errors
    (``stiffness_stderr_model``, ``damping_stderr_model``; ``stiffness_stderr`` and
    ``damping_stderr`` stay the fit's) unless ``--body-uncertainty none``."""
    from ..estimation.body_uncertainty import DEFAULT_BODY_UNCERTAINTY
    from ..estimation.impedance import identify_impedance
    from ..estimation.inertia import impedance_with_body_uncertainty

    if isinstance(prior, str) and prior == "none":
        return identify_impedance(mech, motion, **(fit or {})).to_dict(mech, imposed, gravity, law=law)
    prior = DEFAULT_BODY_UNCERTAINTY if prior is None else prior
    imp, cov, _ = impedance_with_body_uncertainty(mech, motion, prior, fit=fit)
    entry = imp.to_dict(mech, imposed, gravity, law=law)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    iu = ((0, 0), (0, 1), (1, 1))

    def sym(v):
        m = np.zeros((2, 2))
        for (i, j), x in zip(iu, v):
            m[i, j] = m[j, i] = x
        return m.tolist()

    entry["stiffness_stderr_model"] = sym(se[:3])
    entry["damping_stderr_model"] = sym(se[3:])
    entry["stderr_model_note"] = ("the body model's part (first order in its declared uncertainty, the fit's response "
                                  "to the inertial regressor); stiffness_stderr and damping_stderr are the fit's, "
                                  "add in quadrature for the total")
    return entry


def _body_uncertainty(result, mech, motion, law, gravity, method, fraction):
    """The body model's part of every standard error (issue 11, item 3; docs/model-error.md).

    Returns ``(result, sensitivity)``: the result with the part ``model`` propagated
    (``stderr_model``) and the flag ``model_sensitive`` where it dominates the other parts and
    its 95 % half-width exceeds :data:`~pilotdyn.estimation.body_uncertainty.MODEL_SENSITIVE`
    of the value; ``(result, None)`` with ``--body-uncertainty none``.
    """
    from dataclasses import replace

    from ..estimation.body_uncertainty import (DEFAULT_BODY_UNCERTAINTY, MODEL_SENSITIVE,
                                               body_sensitivity)
    from ..estimation.identification import METHODS

    if fraction == "none":
        return result, None
    fraction = DEFAULT_BODY_UNCERTAINTY if fraction is None else fraction
    sens = body_sensitivity(lambda m: METHODS[method](m, motion, law, gravity).law.values, mech, fraction)
    model = sens.stderr
    other = result.stderr
    result = result.with_propagated("model", model, dominated=np.inf)
    flags = tuple(f + (("model_sensitive",) if model[i] > other[i]
                       and 1.96 * model[i] > MODEL_SENSITIVE * abs(result.law.values[i]) else ())
                  for i, f in enumerate(result.flags))
    return replace(result, flags=flags), sens


def _provenance(args, experiment) -> dict:
    """What a result came from: the experiment file (name, resolved path, SHA-256), pilotdyn's
    version and every option of the command, defaults included."""
    from pathlib import Path

    from ..io.files import sha256_of

    options = {k: v for k, v in vars(args).items() if k not in ("func",)}
    return {"experiment": {"file": Path(experiment).name, "path": str(Path(experiment).resolve()),
                           "sha256": sha256_of(experiment)},
            "pilotdyn_version": __version__, "command": args.command, "options": options}


def _comparison(args, paths):
    """Run the law comparison on the experiment files ``paths`` (motion options of ``args``)."""
    from ..validation.law_selection import compare_laws, make_record

    records, imposed = [], None
    for path in paths:
        # the plain command's motion (the laws compared need no preload choice)
        rec = _reconstructed(args, path, label=None)
        records.append(make_record(str(path), rec.mechanism, rec.experiment, rec.motion, rec.gravity))
        if len(paths) == 1 and rec.experiment.truth is not None:
            imposed = rec.experiment.truth.law
    kinds = [k.strip() for k in args.laws.split(",") if k.strip()] if args.laws else None
    return compare_laws(records, kinds, folds=args.folds, resimulate=not args.no_resimulate,
                        imposed=imposed)


@_command
def cmd_compare_laws(args) -> int:
    """``pilotdyn compare-laws``: candidate laws fitted on one or more records and ranked."""
    from pathlib import Path

    from ..io.files import atomic_paths, check_outputs, write_json
    from ..report.html import write_comparison_report
    from ..report.plots import plot_law_comparison

    out = Path(args.output)
    names = ("comparison.json", "comparison.csv", "comparison.png", "report.html")
    check_outputs({f"-o {name}": out / name for name in names}, inputs=args.experiments, folders={"-o": out})
    comparison = _comparison(args, args.experiments)
    data = comparison.to_dict()
    header = ("law,n_parameters,fits,cv_power_relative,residual_predicted_percent,cv_collective_fit_percent,"
              "aic,bic,condition_number,ljung_box_p,undeterminable,reasons")
    lines = [header]
    for c in data["candidates"]:
        ident = c["identifiability"]
        lines.append(",".join([c["law"], str(c["n_parameters"]), str(c["fits"]).lower(),
                               f"{c['cv_power_relative']:.6g}", f"{100 * c['lack_of_fit']:.4g}",
                               "" if c["cv_collective_fit_percent"] is None else f"{c['cv_collective_fit_percent']:.6g}",
                               f"{c['aic']:.2f}", f"{c['bic']:.2f}",
                               "" if ident["condition_number"] is None else f"{ident['condition_number']:.3g}",
                               f"{c['ljung_box']['p_value']:.3g}", " ".join(ident["undeterminable"]),
                               '"' + "; ".join(c["reasons"]).replace('"', "'") + '"']))
    created = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        # all or nothing: the folder's files are staged, then replaced together
        with atomic_paths([out / n for n in names]) as staged:
            f = dict(zip(names, staged))
            plot_law_comparison(comparison, f["comparison.png"])
            Path(f["comparison.csv"]).write_text("\n".join(lines) + "\n", encoding="utf-8")
            write_json(f["comparison.json"], data)
            write_comparison_report(f["report.html"], data, [(f["comparison.png"], "Scores of the candidate "
                                                              "laws (green: fits; the winner outlined)")])
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    print(f"{out}: {len(data['candidates'])} candidate laws on {len(args.experiments)} record(s)")
    print(f"  {'law':<20}{'n_p':>4}{'fits':>6}{'held-out':>11}{'pred. %':>9}{'coll. %':>10}{'BIC':>12}")
    for c in data["candidates"]:
        coll = c["cv_collective_fit_percent"]
        print(f"  {c['law']:<20}{c['n_parameters']:>4}{('yes' if c['fits'] else 'no'):>6}"
              f"{c['cv_power_relative']:>11.3g}{100 * c['lack_of_fit']:>9.1f}"
              f"{('-' if coll is None else f'{coll:.3f}'):>10}{c['bic']:>12.1f}"
              + (" *" if c["law"] == data["winner"] else ""))
    print("  " + data["summary"])
    return 0


@_command
def cmd_paper(args) -> int:
    """``pilotdyn paper``: the paper's tables from the built-in cases (docs/identification.md)."""
    from ..io.files import atomic_paths, check_outputs, write_json
    from ..studies.noise_study import NOISE_CASES, format_noise_table, run_noise_case
    from ..studies.paper import (
        CASES,
        format_noise_poles,
        format_poles,
        format_table,
        noise_poles,
        run_case,
    )

    if args.case and args.all:
        raise PilotdynError("give either --case NAME or --all")
    names = [args.case] if args.case else list(CASES) + (["table14", "table16"] if args.all else [])
    for name in names:
        if name not in CASES and name not in NOISE_CASES:
            raise PilotdynError(f"--case {name!r} is not one of {', '.join(list(CASES) + sorted(NOISE_CASES))}")
    if args.seeds < 1:
        raise PilotdynError(f"--seeds must be at least 1, got {args.seeds}")
    if args.plot and not (len(names) == 1 and names[0] in NOISE_CASES):
        raise PilotdynError("--plot draws a noisy case: give it with --case table14, table16, table14-all or table16-all")
    check_outputs({"--json": args.json, "--plot": args.plot})
    figures = {}
    results = {}
    for name in names:
        if name in NOISE_CASES:
            study = run_noise_case(name, seeds=args.seeds, duration=args.duration)
            if args.plot:
                figures[args.plot] = study
            print(format_noise_table(study), flush=True)
            print()
            poles = noise_poles(study)
            print(format_noise_poles(name, poles), flush=True)
            print()
            results[name] = {**study.to_dict(), "poles": poles}
            continue
        case = run_case(name, progress=None, duration=args.duration)
        print(format_table(case), flush=True)
        print()
        print(format_poles(case), flush=True)
        print()
        results[name] = {"title": case.title,
                         "columns": [{"label": label, "preset": p, "result": r} for label, p, r in case.columns]}
    outputs = [p for p in (args.plot, args.json) if p]
    with atomic_paths(outputs) as staged:
        staged = iter(staged)
        if args.plot:
            from ..report.plots import plot_noise_study

            plot_noise_study(figures[args.plot], next(staged))
        if args.json:
            write_json(next(staged), results)
    return 0


def _law_from_result(path):
    """The identified law of a RESULT.json, every field checked (one line naming the field)."""
    import math
    import numbers

    from ..errors import ExperimentFileError
    from ..io.files import read_text
    from ..model.laws import LAW_KINDS, JointLaw, parameter_layout

    text = read_text(path, f"{path}: the result file", ExperimentFileError)
    try:
        res = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PilotdynError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(res, dict):
        raise PilotdynError(f"{path}: not a RESULT.json of pilotdyn identify (a JSON object is expected)")
    kind = res.get("law")
    if kind not in LAW_KINDS:
        raise PilotdynError(f"{path}: field 'law' must be one of {', '.join(LAW_KINDS)}, got {kind!r}")
    params, _ = parameter_layout(kind)
    entries = res.get("parameters")
    if not isinstance(entries, list) or not all(isinstance(p, dict) for p in entries):
        raise PilotdynError(f"{path}: field 'parameters' is missing or not a list of objects")
    got = [(p.get("joint"), p.get("coordinate"), p.get("name")) for p in entries]
    want = [(p.joint, p.coordinate, p.name) for p in params]
    if got != want:
        raise PilotdynError(f"{path}: field 'parameters' does not list the parameters of law {kind}")
    values = []
    for i, (p, entry) in enumerate(zip(params, entries)):
        v = entry.get("value")
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise PilotdynError(f"{path}: field parameters[{i}].value ({p.label}) must be a finite "
                                f"number, got {v!r}")
        values.append(float(v))
    return res, JointLaw(kind, values)


#: The files ``pilotdyn validate`` writes in its folder (a set: replaced together).
VALIDATE_FILES = ("validation.json", "collective.png", "collective.csv", "bode.png", "feedthrough.json",
                  "report.html")
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == _HDF5_SIGNATURE
    except OSError:
        return False


def _check_same_experiment(result: dict, args) -> None:
    """Refuse a result identified from another experiment file (``--force`` skips it)."""
    from ..io.files import sha256_of

    prov = result.get("provenance") if isinstance(result.get("provenance"), dict) else {}
    recorded = prov.get("experiment", {}) if isinstance(prov.get("experiment"), dict) else {}
    digest = recorded.get("sha256")
    if digest is None:
        print(f"pilotdyn: warning: {args.result} records no experiment (written before provenance was "
              f"recorded); cannot check that it comes from {args.experiment}", file=sys.stderr)
        return
    actual = sha256_of(args.experiment)
    if actual != digest:
        msg = (f"{args.result} was identified from {recorded.get('file', '?')} (SHA-256 {str(digest)[:12]}...), "
               f"not from {args.experiment} (SHA-256 {actual[:12]}...)")
        if not args.force:
            raise PilotdynError(msg + "; give --force to validate it against this experiment anyway")
        print(f"pilotdyn: warning: {msg}; validating anyway (--force)", file=sys.stderr)


@_command
def cmd_validate(args) -> int:
    """``pilotdyn validate``: re-simulation with an identified law, poles, feedthrough, report (docs/validation.md)."""
    from pathlib import Path

    from ..io.files import atomic_paths, check_outputs, write_json
    from ..report.html import write_report
    from ..report.plots import plot_bode, plot_collective
    from ..validation.resimulation import validate

    if _is_hdf5(args.result) and not _is_hdf5(args.experiment):
        raise PilotdynError(f"{args.result} is an HDF5 file and {args.experiment} is not: the arguments "
                            f"are swapped? (usage: pilotdyn validate RESULT.json EXPERIMENT.h5 -o DIR)")
    out = Path(args.output)
    check_outputs({f"-o {name}": out / name for name in VALIDATE_FILES},
                  inputs=[args.result, args.experiment, args.model, args.model_map], folders={"-o": out})
    result, law = _law_from_result(args.result)
    _check_same_experiment(result, args)
    exp, arm, mech, gravity = _load_experiment_and_mechanism(args.experiment, args.model, args.model_map)
    imposed = exp.truth.law if exp.truth is not None else None
    v = validate(mech, exp, law, gravity, imposed=imposed)
    data = v.to_dict()
    data["model"] = arm.record
    written = ["validation.json", "collective.png", "report.html"]
    if not v.diverged:
        written += ["collective.csv", "bode.png", "feedthrough.json"]
    absent = [out / n for n in VALIDATE_FILES if n not in written]  # a stale earlier set's files
    created = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        # all or nothing: the folder's files are staged, then replaced together
        with atomic_paths([out / n for n in written], remove=absent) as staged:
            f = dict(zip(written, staged))
            figures = [(f["collective.png"], "Collective rotation, measured and re-simulated with the "
                                             "identified law")]
            plot_collective(v, f["collective.png"])
            if not v.diverged:
                np.savetxt(f["collective.csv"], np.column_stack([v.time, v.measured, v.resimulated]),
                           delimiter=",", header="time [s],measured [rad],resimulated [rad]", comments="",
                           fmt="%.10g")
                figures.append((f["bode.png"], "Feedthrough frequency response, data (H1) and identified model"))
                plot_bode(v, f["bode.png"])
                write_json(f["feedthrough.json"], v.state_space)
            write_json(f["validation.json"], data)
            write_report(f["report.html"], result, data, figures, str(args.experiment))
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    if v.diverged:
        print(f"pilotdyn: error: the re-simulation diverged: {v.reason} (see {out / 'validation.json'})",
              file=sys.stderr)
        return 3
    print(f"{out}: " + v.summary().replace("\n", "\n  "))
    return 0


def _name_model_coordinates(out: dict, mech) -> None:
    """RESULT.json: each parameter's coordinate by the arm model's own name."""
    from ..model.laws import JOINT_COORDINATES

    for p in out["parameters"]:
        axes, idx = JOINT_COORDINATES[p["joint"]]
        names = [mech.coordinate_names[i] for a, i in zip(axes, idx) if p["coordinate"] in (a, "all")]
        p["model_coordinate"] = names[0] if len(names) == 1 else names


@_command
def cmd_export_osim(args) -> int:
    """``pilotdyn export-osim``: the arm-collective mechanism and its test as an OpenSim model (docs/opensim.md)."""
    from ..io.files import check_outputs
    from ..io.opensim import write_arm_osim

    check_outputs({"-o": args.output}, inputs=[args.experiment, args.result, args.model])
    exp, arm, mech, gravity = _load_experiment_and_mechanism(args.experiment, args.model, None)
    if mech.pose is None:
        raise PilotdynError(f"--model {args.model}: already an OpenSim model; export-osim writes pilotdyn's own "
                            "arm model (a scenario or SUBJECT.toml)")
    if args.result is not None:
        _, law = _law_from_result(args.result)
        origin = f"identified ({args.result})"
    elif exp.truth is not None:
        law, origin = exp.truth.law, "imposed (the file's truth)"
    else:
        raise PilotdynError(f"{args.experiment}: the file has no truth; give the law with --result RESULT.json")
    write_arm_osim(args.output, mech, law, exp.mounts, exp.time, exp.seat_position, gravity)
    print(f"{args.output}: arm-collective mechanism, law {law.kind} {origin}, grasp, "
          f"{len(exp.mounts)} IMU frames, seat motion of {exp.time[-1] - exp.time[0]:.3f} s prescribed; "
          f"gravity {', '.join(f'{g:g}' for g in gravity)} m/s^2")
    return 0


@_command
def cmd_model(args) -> int:
    """``pilotdyn model``: the whole pilot built, placed in the cockpit, written as SUBJECT.toml."""
    from ..io.files import atomic_paths, check_outputs
    from ..io.opensim import write_osim
    from ..model.cockpit_full import FullCockpit, load_cockpit
    from ..model.pilot import build_pilot, pilot_subject
    from ..model.placement import place_pilot, plot_placement, subject_toml

    # before any work: no output may be an input or another output, every folder writable
    check_outputs({"-o": args.output, "--png": args.png, "--osim": args.osim}, inputs=[args.cockpit])
    subject = pilot_subject(args.sex, args.height, args.mass, args.age)
    cockpit = load_cockpit(args.cockpit) if args.cockpit else FullCockpit()
    placement = place_pilot(build_pilot(subject), cockpit)
    text = subject_toml(placement)
    outputs = [args.output] + [p for p in (args.png, args.osim) if p]
    # all or nothing: the three files are staged, then renamed together (io.files.atomic_paths)
    with atomic_paths(outputs) as staged:
        staged = iter(staged)
        next(staged).write_text(text, encoding="utf-8")
        if args.png:
            plot_placement(placement, next(staged))
        if args.osim:
            write_osim(next(staged), placement.pilot, placement.q)
    worst = max(max(e["distance"] for e in placement.errors.values()), 0.0)
    print(f"{args.output}: {subject.sex}, {subject.height:.3f} m, {subject.mass:.2f} kg, 17 bodies; placed in "
          f"{placement.iterations} iterations, largest target miss {worst * 1e3:.3f} mm"
          + (f"; joints at an anatomical limit: {', '.join(placement.at_limit)}" if placement.at_limit else "")
          + (f"; pedals brought {placement.pedal_shift * 1e2:.0f} cm aft to keep the thighs out of the seat pan"
             if placement.pedal_shift > 0 else ""))
    return 0


@_command
def cmd_import(args) -> int:
    """``pilotdyn import``: measured recordings (Xsens exports, cockpit CSV) to an experiment file (docs/import.md)."""
    from ..io.files import atomic_paths, check_outputs, write_json
    from ..io.hdf5 import write_experiment
    from ..io.importer import import_with_report, metadata_inputs

    # before any work: no output may be one of the files the import reads
    check_outputs({"-o": args.output, "--report": args.report}, inputs=metadata_inputs(args.metadata))
    exp, report = import_with_report(args.metadata)
    # the experiment file and its report are replaced together or not at all
    with atomic_paths([args.output] + ([args.report] if args.report else [])) as staged:
        write_experiment(staged[0], exp)
        if args.report:
            write_json(staged[1], report.to_dict())
    print(f"{args.output}: {exp.time.size} samples at {report.sample_rate:g} Hz "
          f"({exp.time[-1]:.2f} s), {int(report.interpolated.sum())} interpolated, global frame "
          f"{report.global_frame}, heading {report.heading_deg:.2f} deg"
          f"{' (estimated)' if report.heading_estimated else ''}")
    clock = report.clock
    if clock.get("method") == "kinematic":
        print(f"  clock offset {1e3 * clock['applied']:+.2f} ms ± {1e3 * clock['stderr']:.2f} ms added to the Xsens "
              f"times (kinematic consistency, relative residual {clock['residual']:.3f})")
    for name, a in report.alignment.items():
        unc = a["uncertainty_deg"]
        print(f"  {name}: mounting {a['method']}, changed by {a['change_deg']:.2f} deg"
              + (f", uncertainty {unc:.2f} deg" if unc is not None else ""))
    return 0


@_command
def cmd_export_measured(args) -> int:
    """``pilotdyn export-measured``: a simulated experiment written as a rig records it (docs/measured.md)."""
    from pathlib import Path

    from ..io.hdf5 import read_experiment
    from ..io.measured import export_measured, load_imperfections

    imp = load_imperfections(args.imperfections)
    exp = read_experiment(args.experiment)
    out = export_measured(exp, args.output, imp, args.seed, Path(args.experiment).name)
    t = out.truth
    print(f"{out.metadata}: Xsens {imp.xsens_rate_hz:g} Hz ({', '.join(p.name for p in out.xsens.values())}), "
          f"cockpit {imp.daq_rate_hz:g} Hz ({out.cockpit.name}); hidden in truth.json: clock offset "
          f"{1e3 * t['clock_offset']:+.1f} ms, heading {t['heading_deg']:g} deg")
    for name, s in t["sensors"].items():
        print(f"  {name}: mounting {s['mounting_error_deg']:.2f} deg and {1e3 * s['offset_error']:.1f} mm "
              f"from nominal, fused orientation error {s['orientation_error_rms_excited_deg']:.2f} deg RMS, "
              f"{len(s['dropped_packets'])} packets lost")
    return 0
