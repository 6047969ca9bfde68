"""The argument parser of ``pilotdyn``: every command's options and help (``docs/cli.md``)."""

from __future__ import annotations

import argparse

import numpy as np

from .. import __version__
from . import commands

__all__ = ["build_parser"]


def _noise_level(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def _integer_at_least(minimum: int, expected: str):
    """An argparse type: an integer of at least ``minimum``; ``expected`` opens its messages."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{expected}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{expected}, got {value}")
        return value
    return parse


_seed = _integer_at_least(0, "a seed is an integer >= 0")
_positive_int = _integer_at_least(1, "expected a positive integer")
_nonnegative_int = _integer_at_least(0, "expected an integer >= 0 (0 to skip)")


def _positive_factors(text: str) -> tuple:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected positive numbers separated by commas, got {text!r}") from None
    if not all(np.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers separated by commas, got {text!r}")
    return values


def _nonnegative_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a duration in s (0 to skip), got {text!r}") from None
    if not np.isfinite(value) or value < 0 or 0 < value < 2:
        raise argparse.ArgumentTypeError(f"expected 0 (skip) or a duration of at least 2 s, got {text!r}")
    return value


def _add_model_options(p):
    p.add_argument("--model", metavar="MODEL", default=None,
                   help="the arm model to use instead of the file's: a scenario TOML or SUBJECT.toml "
                        "(pilotdyn's body model), or an OpenSim arm model ARM.osim (docs/opensim.md)")
    p.add_argument("--model-map", metavar="MAP.toml", default=None,
                   help="with --model ARM.osim: the model's names of pilotdyn's joints and sensors "
                        "(docs/opensim.md)")


def _body_uncertainty(text: str):
    if text.strip().lower() == "none":
        return "none"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a fraction (e.g. 0.10) or none, got {text!r}") from None
    if not (np.isfinite(value) and 0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(f"must be a fraction within 0 and 1 (e.g. 0.10) or none, got {text!r}")
    return value


def _positive_fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a fraction (e.g. 0.01), got {text!r}") from None
    if not (np.isfinite(value) and 0.0 < value < 1.0):
        raise argparse.ArgumentTypeError(f"must be a fraction within 0 and 1, exclusive (e.g. 0.01), got {text!r}")
    return value


def _geometry_uncertainty(text: str):
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be SHOULDER_M,GRIP_M (e.g. 0.02,0.01), got {text!r}") from None
    if len(values) != 2 or not all(np.isfinite(v) and 0.0 <= v < 0.2 for v in values) or not any(values):
        raise argparse.ArgumentTypeError(f"must be two lengths in metres within 0 and 0.2, not both zero "
                                         f"(SHOULDER_M,GRIP_M, e.g. 0.02,0.01), got {text!r}")
    return tuple(values)


def _rate(text: str) -> float:
    if text.lower() in ("off", "none"):
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frequency in Hz, or 0/off, got {text!r}") from None
    if not np.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a frequency >= 0 Hz, got {text!r}")
    return value


#: one line per estimator of ``identify --method`` (help and docs/identification.md)
METHOD_LINES = {
    "power-balance": "least squares of the power balance (Eqs. 19-24), one free preload per coordinate "
                     "(the paper's CL2); exact on noise-free records",
    "power-balance-equilibrium": "the same with the -bias laws' preload restricted to the minimum-norm "
                                 "equilibrium subspace (2 unknowns instead of 6): the noisy records' estimator; "
                                 "assumes the simulator's preload convention",
}

ROUTE_EPILOG = """\
the plain command (no --motion, --method, --noise-weights, --rate-integration) picks the route
from what the file says and prints it (RESULT.json: "route"; docs/identification.md):
  simulated, noise-free     ID+KIN, default weights, free preload (power-balance)
  simulated, noisy          ID+KIN, per-axis inverse-variance weights of the recorded noise,
                            equilibrium-subspace preload for -bias laws (power-balance-equilibrium);
                            + rate integration (ID+KIN+RI) when the gyroscopes are exact and the
                            arm poses noisy
  imported (pilotdyn import) gyro motion (raw gyroscopes and collective through the mechanism),
                            equilibrium-subspace preload for -bias laws
  other, no noise record    ID+KIN, weights from the residuals of a first reconstruction,
                            equilibrium-subspace preload for -bias laws
every option given overrides the corresponding choice."""


def _add_motion_options(p):
    p.add_argument("--motion", default=None, metavar="{kinematic,gyro,direct,truth,MOTION.h5}",
                   help="joint motion: kinematic = over-constrained inverse kinematics of every channel "
                        "(the default for simulated files), gyro = from the raw gyroscopes and the collective "
                        "through the mechanism's kinematics, not the sensors' fused orientations (the default "
                        "for imported files, docs/measured.md), direct = angles straight from the sensor "
                        "orientations, truth = the simulated motion (diagnosis only), or a MOTION.h5 written by "
                        "pilotdyn reconstruct from this experiment (reconstruct once, identify many laws; "
                        "docs/motion-file.md)")
    p.add_argument("--w-position", type=float, default=None, help="K_c of IMU positions, 1/m^2 (over the route's)")
    p.add_argument("--w-orientation", type=float, default=None,
                   help="K_c of IMU orientations, 1/rad^2 (over the route's)")
    p.add_argument("--w-collective", type=float, default=None,
                   help="K_c of the collective angle, 1/rad^2 (over the route's)")
    p.add_argument("--noise-weights", metavar="LEVEL", type=_noise_level, default=None,
                   help="K_c as per-axis inverse variances of this noise level (none, low, high or epsilon), "
                        "or 'file' for the level the experiment file records; default: chosen by the route")
    p.add_argument("--rate-integration", metavar="HZ", type=_rate, default=None,
                   help="coordinates from the integrated gyroscope rates above HZ (ID+KIN+RI), 0 or off for "
                        "none; default: chosen by the route (on when the file records exact gyroscopes "
                        "and noisy arm poses)")
    p.add_argument("--accelerations", choices=("gyroscopes", "accelerometers"), default=None,
                   help="of the gyro motion: gyroscopes = the derivative of the smoothed rates (the default), "
                        "accelerometers = the arm sensors' accelerometers through the mechanism (after an in-record "
                        "fit of each sensor's mounting when the import estimated it; the metadata's mounting as it is "
                        "otherwise); a third to a quarter of the off-diagonal impedance's scatter with a mounting known "
                        "to about 0.25 mm and 0.1 deg, worse with the import's (docs/measured.md)")


def build_parser() -> argparse.ArgumentParser:
    """The ``pilotdyn`` parser: one sub-command per :mod:`pilotdyn.cli.commands` function, each with ``--threads``."""
    from ..estimation.identification import METHODS
    from ..model.laws import LAW_KINDS
    from ..simulation.measurement import NOISE_CHANNEL_SETS

    parser = argparse.ArgumentParser(
        prog="pilotdyn",
        description="Identify the passive biomechanics of a helicopter pilot's arm on the collective.")
    parser.add_argument("--version", action="version", version=f"pilotdyn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="run a virtual vibration test and write its experiment file",
                       description="Run a virtual vibration test (a scenario TOML file or a built-in "
                                   "preset) and write the experiment file (HDF5: the measured channels and the truth, docs/experiment-file.md).")
    p.add_argument("scenario", nargs="?", help="scenario TOML file (schema: docs/scenario.md)")
    p.add_argument("--preset", help="built-in scenario: table5, table6, table9, table11, table12, table12-xyz, table14, table16")
    p.add_argument("-o", "--output", required=True, help="experiment file to write (HDF5)")
    p.add_argument("--noise", type=_noise_level, default=None,
                   help="measurement noise: none, low, high or a fraction epsilon (overrides the scenario)")
    p.add_argument("--noise-seed", type=_seed, default=None, help="seed of the noise draw (an integer >= 0)")
    p.add_argument("--noise-channels", choices=NOISE_CHANNEL_SETS, default=None,
                   help="channels made noisy: all (every measured channel) or the arm sensors' positions and orientations "
                        "(the paper's Section 4.4); overrides the scenario")
    p.add_argument("--plot", metavar="PNG", help="also save a figure of exact against measured sensor positions")
    p.set_defaults(func=commands.cmd_simulate)

    p = sub.add_parser("modes", help="modes of the mechanism linearised about its initial configuration",
                       description="Linearise the arm-collective mechanism of a scenario about its initial "
                                   "configuration (dynamics on the closure's tangent space, gravity stiffness "
                                   "and equilibrium preload included) and print its modes and poles.")
    p.add_argument("scenario", nargs="?", help="scenario TOML file (schema: docs/scenario.md)")
    p.add_argument("--preset", help="built-in scenario: table5, table6, table9, ...")
    p.set_defaults(func=commands.cmd_modes)

    p = sub.add_parser("noise-study", help="ID and ID+KIN over noise draws of a scenario: error statistics",
                       description="Simulate a scenario once (noise-free), then identify the law from "
                                   "N noise draws by direct motion (ID) and kinematic reconstruction "
                                   "(ID+KIN), and print mean and spread of each error (the layout of "
                                   "pilotdyn paper --case table14).")
    p.add_argument("scenario", nargs="?", help="scenario TOML file (schema: docs/scenario.md)")
    p.add_argument("--preset", help="built-in scenario instead of a file")
    p.add_argument("--level", type=_noise_level, default="low", help="noise: low, high or a fraction epsilon (default low)")
    p.add_argument("--seeds", type=int, default=20, help="noise draws, run in parallel (default 20)")
    p.add_argument("--law", default=None,
                   help="law identified (default lvi-bias; a scenario with an orthotropic law needs "
                        "lvo or lvo-bias, checked before any run)")
    p.add_argument("--rate-integration", metavar="HZ", type=float, default=None,
                   help="also the route ID+KIN+RI: coordinates from the integrated gyroscope rates above HZ")
    p.add_argument("--channels", choices=NOISE_CHANNEL_SETS, default="all",
                   help="noisy channels: all (default) or the arm sensors' positions and orientations (the paper's)")
    p.add_argument("--duration", type=float, default=None, help="override the record length, s")
    p.add_argument("--json", metavar="FILE", help="also write every number to a JSON file")
    p.add_argument("--plot", metavar="PNG", help="figure of every seed's errors per route")
    p.set_defaults(func=commands.cmd_noise_study)

    p = sub.add_parser("paper", help="reproduce the paper's numerical study (Tables 5, 6, 9, 11, 12)",
                       description="Simulate the built-in cases, reconstruct the motion from the measured "
                                   "channels, identify the laws and print the tables in the paper's layout.")
    p.add_argument("--case", help="run one case: table5, table6, table9, table11, table12 (the noise-free "
                                  "study, all run by default), or the noisy table14, table16 (noise on the "
                                  "arm sensors' positions and orientations, as the paper) and table14-all, "
                                  "table16-all (noise on every channel)")
    p.add_argument("--json", metavar="FILE", help="also write every number to a JSON file")
    p.add_argument("--duration", type=float, default=None, help="override the record length, s (default 30)")
    p.add_argument("--seeds", type=int, default=20,
                   help="noise draws of the noisy cases table14 and table16 (run in parallel; default 20)")
    p.add_argument("--plot", metavar="PNG", help="with a noisy --case: figure of every seed's errors per route")
    p.add_argument("--all", action="store_true",
                   help="every table of the paper: the noise-free cases, then the noisy table14 and table16")
    p.set_defaults(func=commands.cmd_paper)

    p = sub.add_parser("validate", help="re-simulate with an identified law: fit, poles, feedthrough, report",
                       description="Re-simulate the experiment with the identified law and its measured seat "
                                   "motion; write DIR/validation.json, figures, DIR/feedthrough.json (A, B, C, D) "
                                   "and DIR/report.html. Exits 3 if the re-simulation diverges.")
    p.add_argument("result", help="RESULT.json written by pilotdyn identify")
    p.add_argument("experiment", help="experiment file (HDF5)")
    p.add_argument("-o", "--output", required=True,
                   help="output folder (created if needed; its files are replaced together or not at all)")
    p.add_argument("--force", action="store_true",
                   help="validate a result whose recorded experiment (SHA-256) is not this one")
    _add_model_options(p)
    p.set_defaults(func=commands.cmd_validate)

    p = sub.add_parser("reconstruct", help="reconstruct the joint motion from an experiment's channels",
                       description="Reconstruct the joint motion (q, v, a) of an experiment along the route "
                                   "identify would take, and write it (HDF5).",
                       epilog=ROUTE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", help="experiment file (HDF5)")
    p.add_argument("-o", "--output", required=True, help="motion file to write (HDF5)")
    _add_motion_options(p)
    _add_model_options(p)
    p.set_defaults(func=commands.cmd_reconstruct)

    p = sub.add_parser("compare-laws", help="which law? fit and rank candidate joint laws on records",
                       description="Fit every candidate law by the power balance on one or more records and "
                                   "rank them by blocked cross-validation (power balance and re-simulated "
                                   "collective rotation), BIC/AIC, identifiability and residual tests; say "
                                   "whether any fits at all. Writes DIR/comparison.json, comparison.csv, "
                                   "comparison.png and report.html (docs/laws.md).")
    p.add_argument("experiments", nargs="+", metavar="EXP.h5", help="experiment file(s) of the same arm (HDF5)")
    p.add_argument("--laws", default=None,
                   help="comma-separated candidates (default: every family, isotropic and -ortho, with "
                        "-bias under gravity): " + ", ".join(LAW_KINDS))
    p.add_argument("--folds", type=int, default=5, help="contiguous blocks per record for the cross-validation (default 5)")
    p.add_argument("--no-resimulate", action="store_true",
                   help="skip the cross-validation of the re-simulated collective rotation (the costly part)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    _add_motion_options(p)
    _add_model_options(p)
    p.set_defaults(func=commands.cmd_compare_laws)

    p = sub.add_parser("identify", help="identify a joint law by the power balance (one record) or from "
                                        "several records",
                       description="Identify a joint law from an experiment file by the power balance; "
                                   "print the route taken, the parameters with standard errors and flags, the "
                                   "arm's impedance on (collective, grip) and the identifiability analysis. With "
                                   "several experiment files (different postures): one law, k and r common to them, each "
                                   "record's preload its own (method impedance-stack, docs/identifiability.md).",
                       epilog=ROUTE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="+", help="experiment file(s) (HDF5); several: one law from all")
    p.add_argument("--law", required=True, choices=list(LAW_KINDS) + ["auto"],
                   help="law identified: " + ", ".join(LAW_KINDS) + "; or auto: the winner of "
                        "compare-laws (recorded in RESULT.json as law_comparison; exit 2 if no candidate "
                        "fits) (docs/laws.md)")
    p.add_argument("--laws", default=None, help="with --law auto: the candidates (as compare-laws --laws)")
    p.add_argument("--folds", type=int, default=5, help="with --law auto: cross-validation blocks (default 5)")
    p.add_argument("--no-resimulate", action="store_true",
                   help="with --law auto: skip the cross-validation of the re-simulated collective rotation")
    p.add_argument("--method", default=None, choices=list(METHODS) + ["impedance-stack"],
                   help="estimator; default chosen by the route (several records: impedance-stack, the law "
                        "fitted to the records' impedances, docs/identifiability.md). "
                        + "; ".join(f"{k}: {METHOD_LINES.get(k, '(docs/identification.md)')}" for k in METHODS))
    p.add_argument("-o", "--output", required=True, help="result file to write (JSON)")
    p.add_argument("--no-alignment-uncertainty", action="store_true",
                   help="imported records: leave the import's alignment uncertainty (mounting, clock offset, "
                        "gyroscope bias) out of the standard errors; by default it is propagated by re-running "
                        "motion and fit at +-1 sigma of each (26 re-runs; docs/measured.md)")
    p.add_argument("--noise-draws", type=int, default=None, metavar="N",
                   help="imported records: the sensor noise's share of the standard errors from N re-runs with one "
                        "more draw of the gyroscopes' and collective's noise at rest (default 10; 0 for none)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="imported records: the whole chain's error (above all the motion reconstruction's bias) "
                        "from N parametric-bootstrap draws: the nearest physical law simulated under the record's "
                        "seat motion, exported through the declared sensor model, imported and identified again; "
                        "every standard error is at least the draws' RMS error and RESULT.json gives the bias and "
                        "bias-corrected values (default 6; 0 for none; about 5 s of CPU per draw on 30 s; "
                        "docs/measured.md)")
    p.add_argument("--body-uncertainty", metavar="FRACTION|none", type=_body_uncertainty, default=None,
                   help="relative standard deviation of every segment's mass, centre of mass and inertia "
                        "and of the collective's mass, propagated into every standard error and flag "
                        "(default 0.10, pilotdyn's assumption for de Leva's regressions, docs/model-error.md); "
                        "none: the noise part only")
    p.add_argument("--inertia", choices=["nominal", "estimate"], default="nominal",
                   help="nominal (default): the body model's masses, centres of mass and inertias as given, their "
                        "uncertainty propagated (--body-uncertainty); estimate: the identifiable combinations of the "
                        "segments' and the collective's inertial corrections estimated with the law, regularised "
                        "towards the body model by --body-uncertainty (Gaussian prior); RESULT.json's inertia says "
                        "which combinations the record(s) determine, and the law's standard errors include the "
                        "factors' posterior uncertainty (linear laws; docs/model-error.md); on an imported record "
                        "each combination's standard error is at least the chain bootstrap's error of it; with "
                        "--bootstrap 0, and on a noisy simulated or a measured file (no chain bootstrap), none "
                        "is called determined")
    p.add_argument("--collective-uncertainty", metavar="FRACTION", type=_positive_fraction, default=None,
                   help="with --inertia estimate: the prior relative standard deviation of the collective's mass "
                        "(lever and grip head; its inertia with it), e.g. 0.01 once it is weighed (default: "
                        "--body-uncertainty's)")
    p.add_argument("--cocontraction", choices=["none", "common"], default="none",
                   help="several records: 'none' (default) takes each record's preload as its minimum-norm "
                        "equilibrium preload (said in RESULT.json); 'common' also estimates six co-contraction "
                        "moments common to the records (needs more than 4 records to be determined and tested; "
                        "docs/identifiability.md)")
    p.add_argument("--geometry-uncertainty", metavar="SHOULDER_M,GRIP_M", type=_geometry_uncertainty, default=None,
                   help="standard deviations (m) of each coordinate of the shoulder centre and of the grip point "
                        "along the hand, e.g. 0.02,0.01: propagated into every standard error (stderr_geometry; "
                        "8 more reconstructions of the motion, one record; default: not propagated, "
                        "docs/model-error.md)")
    p.add_argument("--impedance-weighting", choices=("auto", "noise", "none"), default="auto",
                   help="the fit of RESULT.json's 2x2 impedance (one record): noise = each equation weighted per "
                        "frequency by its modelled noise, the coupling from the collective equation while the "
                        "motion's collective coordinate is the collective sensor's (collective share >= 0.95), from "
                        "both equations for better gyroscopes; none = every frequency alike, the coupling from both "
                        "equations; auto (default) = noise on a gyroscope motion whose accelerations are the "
                        "differentiated rates, none otherwise (docs/identification.md); the chain bootstrap's "
                        "draws use the same")
    _add_motion_options(p)
    _add_model_options(p)
    p.set_defaults(func=commands.cmd_identify)

    p = sub.add_parser("design", help="choose the records (collective positions) that determine a law, before any test",
                       description="Experiment design (docs/identifiability.md): from a scenario, choose N records "
                                   "(lever elevation, hinge position, seat excitation axes and weights) by the "
                                   "D-optimal criterion on the predicted "
                                   "covariance of the law's k and r (method impedance-stack); write DIR/record-1.toml "
                                   "... (complete scenarios for pilotdyn simulate) and DIR/design.json with the "
                                   "predicted standard error of every parameter.")
    p.add_argument("scenario", nargs="?", help="scenario TOML file to start from")
    p.add_argument("--preset", help="built-in scenario instead of a file")
    p.add_argument("--law", required=True, choices=["lvi", "lvi-bias", "lvo", "lvo-bias"])
    p.add_argument("--records", type=int, required=True, help="number of records (1 to 8)")
    p.add_argument("--noise", type=_noise_level, default="low",
                   help="noise on every channel for the prediction: low (default), high or epsilon")
    p.add_argument("--seed", type=int, default=1, help="seed of the prediction's noise draw")
    p.add_argument("--no-placement", action="store_true",
                   help="check candidate postures with the arm alone, without placing the whole pilot again")
    p.add_argument("--sensor-requirements", type=_nonnegative_seconds, default=10.0, metavar="SECONDS",
                   help="also measure, on a record of SECONDS of the scenario's test, the sensor accuracy "
                        "(gyroscope and accelerometer noise, mounting, orientation) at which each per-joint k "
                        "and r stays within 10 %% / 25 %% (design.json 'sensor_requirements' and the screen; "
                        "default 10 s, about 4 s of CPU; 0: skip; docs/measured.md)")
    p.add_argument("--impedance-requirements", type=_nonnegative_int, default=4, metavar="SEEDS",
                   help="also measure, on SEEDS virtual measured records per collective sensor and excitation "
                        "amplitude (the scenario's test exported with --imperfections, imported, plain route), "
                        "the error of the arm's 2x2 impedance with collective sensors of 12, 14 and 16 bits and "
                        "an exact one, and each record's information limit (the Cramér-Rao bound of its "
                        "collective angle and grip rate: no unbiased estimator scatters less) and the records "
                        "a 5 %% standard error needs at best (design.json 'impedance_requirements' and the "
                        "screen; default 4, about 2 s of CPU per record of 30 s; 0: skip; docs/measured.md)")
    p.add_argument("--impedance-amplitudes", type=_positive_factors, default=(1.0, 2.0), metavar="F1,F2,...",
                   help="factors of the scenario's seat RMS acceleration tried by --impedance-requirements "
                        "(default 1,2)")
    p.add_argument("--imperfections", default="realistic", metavar="FILE|realistic|perfect|calibrated-mounting",
                   help="the rig of --impedance-requirements, as for export-measured (default 'realistic'); "
                        "its collective sensor is the one varied")
    p.add_argument("-o", "--output", required=True, help="output folder (record files are never overwritten)")
    p.set_defaults(func=commands.cmd_design)

    p = sub.add_parser("export-osim", help="write the arm-collective mechanism and its test as an OpenSim model",
                       description="Write the experiment's arm-collective mechanism as an OpenSim 4 model (.osim): "
                                   "bodies, joints, the grasp (WeldConstraint), the law (one SpringGeneralizedForce "
                                   "per coordinate, the preload as its rest length), the IMU frames and the seat "
                                   "motion as prescribed coordinates, so that OpenSim can simulate the test "
                                   "(docs/opensim.md).")
    p.add_argument("experiment", help="experiment file (HDF5)")
    p.add_argument("-o", "--output", required=True, help=".osim file to write")
    p.add_argument("--result", metavar="RESULT.json", default=None,
                   help="the law to write: an identified one (default: the file's imposed law, its truth)")
    p.add_argument("--model", metavar="MODEL", default=None,
                   help="pilotdyn's body model to use instead of the file's: a scenario TOML or SUBJECT.toml")
    p.set_defaults(func=commands.cmd_export_osim)

    from .study import register_cli as register_study

    p = sub.add_parser(
        "import", help="import measured data (Xsens exports and cockpit CSV) into an experiment file",
        description="Read the Xsens exports and cockpit CSV files that a metadata TOML names, "
                    "synchronise and resample them, estimate the sensor mounting and write the "
                    "experiment file (schema: docs/import.md).")
    p.add_argument("metadata", help="metadata TOML (docs/import.md)")
    p.add_argument("-o", "--output", required=True, help="experiment file to write (HDF5)")
    p.add_argument("--report", metavar="JSON", help="also write the import report (gaps, alignment)")
    p.set_defaults(func=commands.cmd_import)

    p = sub.add_parser(
        "export-measured", help="write a simulated experiment as a measured set (Xsens exports, cockpit CSV, metadata)",
        description="Write a simulated experiment the way a test rig records it: MT Manager 4.x exports "
                    "of both IMUs (100 Hz, sensor noise and bias, the sensors' own fusion filter, lost "
                    "packets), the cockpit CSV on its own 1 kHz clock with an unknown offset, a "
                    "quantised collective sensor, the mounting unknown, a static interval first, and "
                    "DIR/metadata.toml for 'pilotdyn import' (docs/measured.md). DIR/truth.json holds "
                    "what the rig hid.")
    p.add_argument("experiment", help="simulated experiment file (HDF5, from 'pilotdyn simulate')")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder to write (created if needed)")
    p.add_argument("--imperfections", default="realistic", metavar="FILE|realistic|perfect|calibrated-mounting",
                   help="'realistic' (default: the MTx figures of docs/measured.md), 'perfect' (exact "
                        "channels, same layout), 'calibrated-mounting' (realistic, but the metadata states each "
                        "sensor's mounting as a calibration gives it, within 0.1 deg and 0.25 mm), or a TOML file "
                        "overriding fields of 'realistic'")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.set_defaults(func=commands.cmd_export_measured)

    p = sub.add_parser(
        "model", help="whole-pilot model from anthropometry, placed in the cockpit; OpenSim export",
        description="Build the 17-body pilot (de Leva 1996) from sex, height and mass, place it in the "
                    "cockpit by the kineto-static analysis and write SUBJECT.toml (docs/pilot.md), "
                    "optionally a figure and an OpenSim 4 model.")
    p.add_argument("--sex", required=True, choices=["male", "female"])
    p.add_argument("--height", required=True, type=float, help="stature, m (1.40 to 2.10)")
    p.add_argument("--mass", required=True, type=float, help="body mass, kg (40 to 150)")
    p.add_argument("--age", type=float, default=None, help="years (18 to 65; recorded only)")
    p.add_argument("--cockpit", metavar="FILE", help="cockpit TOML file (default: the medium-helicopter cockpit)")
    p.add_argument("-o", "--output", required=True, help="SUBJECT.toml to write")
    p.add_argument("--png", metavar="FILE", help="also draw the placed pilot (side and front views)")
    p.add_argument("--osim", metavar="FILE", help="also write an OpenSim 4 model (.osim) in the placed pose")
    p.set_defaults(func=commands.cmd_model)

    register_study(sub)
    for p in sub.choices.values():
        p.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                       help="threads of the numerical kernels (BLAS/OpenMP, via threadpoolctl); default "
                            "$PILOTDYN_THREADS or 1, which does not collapse on a busy machine "
                            "(docs/performance.md)")
    return parser
