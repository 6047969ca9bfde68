"""The paper's numerical study (Section 4.1): built-in cases, identification, tables.

``pilotdyn paper`` simulates each built-in scenario, reconstructs its motion from the
measured channels by the over-constrained kinematic inversion (never from the truth),
identifies the laws by the power balance and prints the tables in the paper's layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation.identification import FLAG_ABBREVIATIONS, identify_power_balance
from ..estimation.impedance import format_impedance, identify_impedance
from ..estimation.reconstruction import reconstruct
from ..io.scenario import load_preset, scenario_gravity
from ..model.linearization import Mode, match_modes
from ..report.text import cell_number, cell_signed, mode_rows, text_table
from ..simulation.run import run_scenario
from ..validation.resimulation import validate

__all__ = ["CASES", "POLE_TABLES", "run_case", "format_table", "format_poles"]

# the paper's pole table that goes with each case
POLE_TABLES = {"table5": "Poles (LVI, without gravity)", "table6": "Table 7: identified system poles (LVI, with gravity)",
               "table9": "Table 10: identified system poles (LVO, without gravity, heave only)",
               "table11": "Poles (LVO, without gravity, all axes)",
               "table12": "Table 13: identified system poles (LVO, with gravity)"}

# case -> (title, [(column label, preset, law)])
CASES = {
    "table5": ("Table 5: LVI law, without gravity", [("identified", "table5", "lvi")]),
    "table6": ("Table 6: LVI law, with gravity (CL1 = lvi, CL2 = lvi-bias)",
               [("CL1", "table6", "lvi"), ("CL2", "table6", "lvi-bias")]),
    "table9": ("Table 9: LVO law, without gravity, heave only", [("identified", "table9", "lvo")]),
    "table11": ("Table 11: LVO law, without gravity, all axes", [("identified", "table11", "lvo")]),
    "table12": ("Table 12: LVO law with bias, with gravity (Z exc., XYZ exc.)",
                [("Z exc.", "table12", "lvo-bias"), ("XYZ exc.", "table12-xyz", "lvo-bias")]),
}


@dataclass(frozen=True)
class CaseResult:
    name: str
    title: str
    columns: tuple  # (label, preset, result dict)


def run_case(name: str, progress=None, duration: float | None = None,
             validate_results: bool = True, experiments: dict | None = None) -> CaseResult:
    """Run one case: simulate, reconstruct, identify and validate each of its columns.

    Each preset of the case is simulated once (with its measurement noise) and its motion
    reconstructed from the measured channels (:func:`pilotdyn.estimation.reconstruction.reconstruct`);
    each column's law is then identified by the power balance on that motion.

    Parameters
    ----------
    name : str
        A key of :data:`CASES` (``table5``, ``table6``, ``table9``, ``table11``, ``table12``).
    progress : bool, optional
        Progress bars of the simulations and re-simulations on standard error (default: when
        it is a terminal).
    duration : float, optional
        s, record length; default the presets' (30 s).
    validate_results : bool
        Also re-simulate each identified law and compare it with the experiment
        (:func:`pilotdyn.validation.resimulation.validate`); its result goes under ``validation``.
    experiments : dict, optional
        ``{preset: Experiment}``: records used instead of simulating those presets (e.g. a
        record with one measured channel altered). The identification reads only their
        measured channels; ``truth.law`` and ``truth.gravity`` give the imposed values the
        errors are computed against and the gravity switch.

    Returns
    -------
    CaseResult
        ``columns`` holds ``(label, preset, entry)`` per column, ``entry`` the RESULT dict
        (``Identification.to_dict`` against the imposed law).

    Raises
    ------
    KeyError
        If ``name`` is not a case.
    """
    title, columns = CASES[name]
    cache = {}
    out = []
    for label, preset, law in columns:
        if preset not in cache:
            scenario = load_preset(preset)
            if duration is not None:
                scenario = scenario.with_test(duration=duration)
            if experiments is not None and preset in experiments:
                exp = experiments[preset]
            else:
                exp = run_scenario(scenario, progress=progress)
            mech = scenario.model.build_mechanism()
            # gravity as the record's scenario declares it, never the truth group's
            g = scenario_gravity(exp.scenario, f"{preset} (scenario attribute)")
            motion = reconstruct(mech, exp, gravity=g, progress=progress)
            cache[preset] = (exp, mech, motion, identify_impedance(mech, motion, progress=progress), g)
        exp, mech, motion, impedance, g = cache[preset]
        result = identify_power_balance(mech, motion, law, g)
        entry = result.to_dict(exp.truth.law)
        entry["impedance"] = impedance.to_dict(mech, exp.truth.law, g, law=result.law)
        if validate_results:
            # the experiment itself is the imposed law's response: its poles are the imposed ones
            entry["validation"] = validate(mech, exp, result.law, g, imposed=exp.truth.law,
                                           progress=progress, resimulate_imposed=False).to_dict()
        out.append((label, preset, entry))
    return CaseResult(name, title, tuple(out))


def format_table(case: CaseResult) -> str:
    """The case as a text table: joint, parameter, imposed, then identified, error % and flags
    per column, in fixed-width columns (errors signed).

    Parameters
    ----------
    case : CaseResult
        From :func:`run_case`.

    Returns
    -------
    str
        The title, the table and its notes, lines joined by newlines.
    """
    multi = len(case.columns) > 1
    header = [["joint", "param.", "imposed"]]
    align = "llr"
    for label, _, _ in case.columns:
        header[0] += [f"identified {label}" if multi else "identified", "error %", "flags"]
        align += "rrl"
    rows = {}
    order = []
    for ci, (_, _, res) in enumerate(case.columns):
        for p in res["parameters"]:
            key = (p["joint"], p["name"], p["coordinate"])
            if key not in rows:
                rows[key] = {"imposed": p.get("imposed")}
                order.append(key)
            rows[key][ci] = p
    joint_order = {"wrist": 0, "elbow": 1, "shoulder": 2}
    name_order = {"k": 0, "r": 1, "m0": 2}
    order.sort(key=lambda k: (joint_order[k[0]], name_order[k[1]], k[2]))
    body = []
    last_joint = None
    for key in order:
        joint, name, coord = key
        pname = name if coord == "all" else f"{name}_{coord}"
        cells = [joint if joint != last_joint else "", pname, cell_number(rows[key]["imposed"])]
        last_joint = joint
        for ci in range(len(case.columns)):
            p = rows[key].get(ci)
            if p is None:
                cells += ["-", "-", ""]
                continue
            err = p.get("error_percent") if name != "m0" else None
            flags = ",".join(FLAG_ABBREVIATIONS[f] for f in p["flags"])
            cells += [cell_number(p["value"]), cell_signed(err), flags]
        body.append(cells)
    lines = [case.title] + text_table(header, body, align)
    for label, preset, res in case.columns:
        lines.append(f"  {label}: preset {preset}, law {res['law']}, motion {res['motion']}, "
                     f"condition number {res['condition_number']:.2e}, residual RMS {res['residual_rms']:.2e} W")
        dp = res.get("damping_power")
        if dp is not None and dp.get("error_percent") is not None:
            lines.append(f"  {label}: power dissipated by the dampings along the record {dp['value']:.4g} W "
                         f"(imposed {dp['imposed']:.4g} W, error {dp['error_percent']:.2g} %, "
                         f"se {dp['stderr']:.2g} W)")
    shown = set()
    for label, preset, res in case.columns:
        if preset not in shown and "impedance" in res:
            shown.add(preset)
            lines.append(f"  {label} (preset {preset}):")
            lines.append(format_impedance(res["impedance"], indent="  "))
    lines.append("  m0 rows: the imposed value is the equilibrium preload; flags: poor = standard error > 10 % "
                 "of the value, NONPHYS = negative stiffness or damping, corr = estimate correlated with another "
                 "k or r (|rho| >= 0.95): the record determines their combination better than each")
    return "\n".join(lines)


def _pole_cells(pole) -> tuple[str, str]:
    """Frequency and damping cells of one pole dict; ``*`` not stable across orders, ``!`` unstable."""
    if pole is None:
        return "-", "-"
    mode = Mode.from_dict(pole)
    return f"{mode.frequency_hz:.3f}", f"{mode.damping_ratio:.3f}{mode.flags()}"


def pole_table(columns: list, linear: list) -> list:
    """Rows of a pole table: N4SID poles matched to the linearised mechanism's modes.

    Each row is one mode of the first linearised column; the poles of every N4SID column and
    the modes of every other linearised column are paired with them by
    :func:`pilotdyn.report.text.mode_rows` (least total pole distance
    ``|s_mode - s| / |s_mode|``, each within 15 %; one per row and column); the poles (and
    linearised modes) that match no mode get rows of their own below, marked ``(no mode)``.

    Parameters
    ----------
    columns : list of (str, list of dict or None)
        Header and poles (``frequency_hz``, ``damping_ratio``, optional
        ``stable_across_orders``, ``unstable``) of each N4SID model; None when missing.
    linear : list of (str, list of dict)
        Header and modes of each linearised mechanism.

    Returns
    -------
    list of str
        Header lines, a rule and rows (:func:`pilotdyn.report.text.text_table`).
    """
    groups = [poles or [] for _, poles in columns + linear]
    ref = [Mode.from_dict(m) for m in (linear[0][1] if linear else [])]
    header = [["pole", ""], ["", ""]]
    align = "ll"
    for h, _ in columns + linear:
        header[0] += [h, ""]
        header[1] += ["f, Hz", "damping"]
        align += "rr"
    body = []
    for n, (on_mode, cells) in enumerate(mode_rows(ref, [[Mode.from_dict(p) for p in g] for g in groups])):
        row = [str(n + 1), "mode" if on_mode else "(no mode)"]
        for g, j in zip(groups, cells):
            row += list(_pole_cells(g[j] if j is not None else None)) if on_mode or j is not None else ["", ""]
        body.append(row)
    return text_table(header, body, align)


def _orders(subspace: dict, names) -> str:
    parts = []
    for label, key in names:
        d = subspace.get(key) if subspace else None
        if d:
            sv = ", ".join(f"{x:.2g}" for x in d["singular_values"][:4])
            parts.append(f"{label} order {d['order']} (singular values {sv}, ...)")
    return "; ".join(parts)


POLE_NOTE = ("  N4SID from the seat acceleration of the excited axes to the collective rotation, first second left "
             "out, decimated to the excited band; order at the largest gap of the Hankel singular values; "
             "* = not found within 1 % / 0.05 at the next two orders, ! = unstable; linearised = the "
             "mechanism's modes about the initial configuration (a mode the record does not excite has no "
             "N4SID pole; a linearised column equal to an earlier one to 1e-9 is shown once)")


def _same_modes(a: list, b: list) -> bool:
    """Whether two lists of mode dicts are the same modes to 1e-9 (paired by match_modes)."""
    m = match_modes([Mode.from_dict(x) for x in a], [Mode.from_dict(x) for x in b])
    if len(a) != len(b) or m.unmatched_reference:
        return False
    return bool(np.allclose([[r.frequency_hz, r.damping_ratio] for r, _ in m.pairs],
                            [[e.frequency_hz, e.damping_ratio] for _, e in m.pairs], rtol=1e-9, atol=1e-12))


def format_poles(case: CaseResult) -> str:
    """Pole table: N4SID models of the experiment (imposed law) and of its re-simulation with
    the identified law, beside the modes of the linearised mechanism; frequency (Hz), damping.

    Columns that share a preset share one imposed column; otherwise each has its own. The
    order of each model is chosen from the data (Hankel singular values) and printed below
    with the decimation; poles not stable across orders or unstable are marked.

    Parameters
    ----------
    case : CaseResult
        From :func:`run_case` with ``validate_results=True`` (columns without a validation
        print ``-``).

    Returns
    -------
    str
        The table, lines joined by newlines (no trailing newline); frequencies in Hz,
        damping ratios dimensionless.
    """
    lines = [POLE_TABLES.get(case.name, "Poles")]
    vals = [res.get("validation") for _, _, res in case.columns]
    presets = [preset for _, preset, _ in case.columns]
    shared = len(set(presets)) == 1
    cols, linear = [], []
    for i, ((label, preset, _), v) in enumerate(zip(case.columns, vals)):
        v = v or {"poles": {}, "linear_modes": {}}
        if not shared or i == 0:
            cols.append(("N4SID imposed" if shared else f"N4SID imp. {label}", v["poles"].get("measured", [])))
            if "imposed" in v["linear_modes"]:
                linear.append(("lin. imposed" if shared else f"lin. imp. {label}", v["linear_modes"]["imposed"]))
        cols.append((f"N4SID id. {label}" if len(case.columns) > 1 else "N4SID identified",
                     v["poles"].get("identified")))
    for (label, _, _), v in zip(case.columns, vals):
        if v and "identified" in v["linear_modes"]:
            linear.append((f"lin. id. {label}" if len(case.columns) > 1 else "lin. identified",
                           v["linear_modes"]["identified"]))
    unique = []
    for h, modes in linear:   # the same law linearised twice (e.g. Z and XYZ excitation) shows once
        if not any(_same_modes(other, modes) for _, other in unique):
            unique.append((h, modes))
    lines += pole_table(cols, unique)
    for (label, _, _), v in zip(case.columns, vals):
        if v is None:
            continue
        if v["diverged"]:
            lines.append(f"  {label}: re-simulation diverged: {v['reason']}")
        else:
            lines.append(f"  {label}: re-simulation fit {v['fit_percent']:.3f} %; {v.get('inputs_note', '')}")
        orders = _orders(v.get("subspace"), (("imposed", "measured"), ("identified", "identified")))
        if orders:
            sub = v["subspace"]["measured"]
            lines.append(f"  {label}: {orders}; decimated by {sub['decimation']} to {sub['sample_rate_hz']:g} Hz")
    lines.append(POLE_NOTE)
    return "\n".join(lines)


NOISE_POLE_TABLES = {"table14": "Table 15: identified system poles (low noise level)",
                     "table16": "Table 17: identified system poles (high noise level)"}


def noise_poles(study) -> dict:
    """Poles of the laws identified on the first noise draw of a noisy study (Tables 15, 17).

    The experiment is simulated again (same preset and length), the draw re-applied; each
    route's law is validated against that noisy record: ``imposed`` are the poles of the exact
    (noise-free) response, ``ID`` and ``ID+KIN`` those of the re-simulations with the
    identified laws, or the reason they diverged; ``linear_modes`` the imposed law's
    linearised mechanism. Poles are dicts ``frequency_hz``, ``damping_ratio``,
    ``stable_across_orders``, ``unstable``.
    """
    from ..model.laws import JointLaw
    from ..model.linearization import linearize
    from ..simulation.measurement import NOISE_CHANNEL_SETS, apply_measurement_noise
    from ..validation.resimulation import excited_axes, modes_of_response
    from .noise_study import PRESET

    scenario = load_preset(PRESET).with_test(duration=study.duration)
    exact = run_scenario(scenario, progress=False)
    mech = scenario.model.build_mechanism()
    channels = study.channels if study.channels in NOISE_CHANNEL_SETS else study.channels.split(",")
    noisy = apply_measurement_noise(exact, study.level, study.seeds[0], channels=channels)
    keep = exact.time >= exact.time[0] + 1.0
    acc = exact.seat_acceleration[keep]
    ident = modes_of_response(acc[:, list(excited_axes(acc))], exact.collective_angle[keep], exact.sample_rate)
    lin = linearize(mech, scenario.test.law, scenario.test.gravity)
    out = {"imposed": [p.to_dict() for p in ident.poles], "imposed_subspace": ident.to_dict(),
           "linear_modes": [m.to_dict() for m in lin.modes()],
           "seed": int(study.seeds[0])}
    out["routes"] = list(study.routes)
    for route in study.routes:
        res = study.per_seed[0][route]
        law = JointLaw(res["law"], [p["value"] for p in res["parameters"]])
        v = validate(mech, noisy, law, scenario.test.gravity, resimulate_imposed=False).to_dict()
        out[route] = {"diverged": v["diverged"], "reason": v["reason"], "fit_percent": v["fit_percent"],
                      "poles": v["poles"].get("identified"),
                      "order": v["subspace"].get("identified", {}).get("order")}
    return out


def format_noise_poles(name: str, poles: dict) -> str:
    """The layout of Tables 15 and 17: pole, imposed, ID, ID+KIN (and ID+KIN+RI if run), beside
    the imposed law's linearised modes.

    Parameters
    ----------
    name : str
        ``table14`` or ``table16``.
    poles : dict
        From :func:`noise_poles`.

    Returns
    -------
    str
    """
    routes = poles.get("routes", ["ID", "ID+KIN"])
    lines = [NOISE_POLE_TABLES.get(name, "Poles") + f" (noise seed {poles['seed']})"]
    cols = [("N4SID imposed", poles["imposed"])] + [(f"N4SID {r}", poles[r]["poles"]) for r in routes]
    lines += pole_table(cols, [("lin. imposed", poles.get("linear_modes", []))])
    sub = poles.get("imposed_subspace")
    if sub:
        lines.append(f"  imposed: order {sub['order']} (singular values "
                     + ", ".join(f"{x:.2g}" for x in sub["singular_values"][:4]) + ", ...)")
    for route in routes:
        r = poles[route]
        lines.append(f"  {route}: " + (f"re-simulation diverged: {r['reason']}" if r["diverged"]
                                       else f"re-simulation fit {r['fit_percent']:.2f} %, order {r['order']}"))
    lines.append(POLE_NOTE)
    return "\n".join(lines)
