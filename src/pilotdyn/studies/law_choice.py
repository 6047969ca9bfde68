"""The law-choice study (``docs/laws.md``, ``bench/law_choice.py``): does the comparison of
:mod:`pilotdyn.validation.law_selection` find the family a record was made with?

Virtual tests of the ``table6`` preset (gravity, heave, Table 4 stiffnesses and dampings) with
each law family in turn, its nonlinearity sized on the record's own motion so that it can be
seen: at the RMS joint angle ``q_ref`` and rate ``v_ref`` of the linear run (per joint, on its
most excited axis) the polynomial term is a quarter of the linear one (``k3 = k / (4
q_ref²)``), the exponential law's curvature is ``theta = 2 q_ref`` with 70 % of the stiffness
on the positive side, and the quadratic damping is half the linear one (``r2 = r / (2
v_ref)``). The excitation moves the joints by about 0.15 deg RMS, so these arms stiffen about a
hundred times faster than the passive moment-angle curves of the literature (Riener and
Edrich 1999: curvatures of tenths of a radian); with such real curvatures the nonlinear
terms would be below 1e-3 of the linear ones and a linear law would be the right choice.

Noise: ``none``, or a level on the arm sensors' poses (the paper's Section 4.4 case), the
motion reconstructed with the inverse-variance weights of the level and the rate integration
at 0.05 Hz (the route ``docs/noise-study.md`` recommends there).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..model.laws import JointLaw, kind_of

__all__ = ["STUDY_FAMILIES", "study_law", "LawChoiceRun", "run_law_choice", "selection_rate", "Q_REF", "V_REF"]

STUDY_FAMILIES = ("lv", "cubic", "exp", "drag")
#: Table 4 (N m/rad, N m s/rad)
TABLE4 = {"wrist": (99.1, 0.991), "elbow": (3.5, 0.035), "shoulder": (4.0, 0.040)}
#: RMS angle (rad) and rate (rad/s) of the linear table6 run on each joint's most excited axis
#: (wrist x, elbow z, shoulder z; ``pilotdyn simulate --preset table6``, after the first second)
Q_REF = {"wrist": 0.00115, "elbow": 0.00268, "shoulder": 0.00235}
V_REF = {"wrist": 0.0671, "elbow": 0.0655, "shoulder": 0.0585}


def study_law(family: str) -> JointLaw:
    """The study's isotropic law of a family (without preload: gravity gives it one).

    Parameters
    ----------
    family : {'lv', 'cubic', 'exp', 'drag'}

    Returns
    -------
    JointLaw
        Kind ``lvi``, ``cubic``, ``exp`` or ``drag`` (module docstring for the values).
    """
    table = {}
    for joint, (k, r) in TABLE4.items():
        if family == "lv":
            table[joint] = {"k": k, "r": r}
        elif family == "cubic":
            table[joint] = {"k": k, "k3": k / (4.0 * Q_REF[joint] ** 2), "r": r}
        elif family == "exp":
            table[joint] = {"k_pos": 0.7 * k, "k_neg": 0.3 * k, "theta": 2.0 * Q_REF[joint], "r": r}
        elif family == "drag":
            table[joint] = {"k": k, "r": r, "r2": r / (2.0 * V_REF[joint])}
        else:
            raise ValueError(f"unknown family {family!r}")
    return JointLaw.from_table(kind_of(family, True, False), table)


@dataclass(frozen=True)
class LawChoiceRun:
    """One record of the study and its comparison."""

    family: str
    level: object
    seed: int
    comparison: object
    imposed: JointLaw
    record: object


def run_law_choice(family: str, level="none", seed: int = 1, duration: float = 10.0,
                   candidates=None, resimulate: bool = False, folds: int = 5) -> LawChoiceRun:
    """Simulate a record with the study law of ``family`` and compare the candidates on it.

    Parameters
    ----------
    family : {'lv', 'cubic', 'exp', 'drag'}
    level : str or float
        Noise on the arm sensors' poses: ``none``, ``low``, ``high`` or a fraction.
    seed : int
        Seed of the excitation and of the noise draw.
    duration : float
        s, record length.
    candidates : sequence of str, optional
        Default: the four isotropic families with preload.
    resimulate : bool
        Cross-validate the re-simulated collective rotation too.
    folds : int

    Returns
    -------
    LawChoiceRun
    """
    from ..estimation.reconstruction import ReconstructionWeights, integrate_rates, reconstruct
    from ..io.scenario import load_preset
    from ..simulation.measurement import apply_measurement_noise
    from ..simulation.run import run_scenario
    from ..validation.law_selection import compare_laws, make_record
    from .noise_study import noise_weights

    s = load_preset("table6")
    s = s.with_test(duration=duration, law=study_law(family), excitation=replace(s.test.excitation, seed=seed))
    exact = run_scenario(s, progress=False, noise_level="none")
    exp = apply_measurement_noise(exact, level, seed, s.test.noise.cutoff, "arm-pose")
    mech = s.model.build_mechanism()
    noisy = level not in ("none", 0, 0.0)
    weights = noise_weights(exp, level) if noisy else ReconstructionWeights()
    g = exp.gravity                                    # the record's own, never the truth's
    motion = reconstruct(mech, exp, weights, gravity=g)
    if noisy:
        motion = integrate_rates(mech, motion, 0.05)
    record = make_record(f"{family}-{level}-{seed}", mech, exp, motion, g)
    kinds = candidates or tuple(kind_of(f, True, True) for f in STUDY_FAMILIES)
    comparison = compare_laws([record], kinds, folds=folds, resimulate=resimulate, progress=False,
                              imposed=exact.truth.law)
    return LawChoiceRun(family=family, level=level, seed=seed, comparison=comparison,
                        imposed=exact.truth.law, record=record)


def _winner_family(run: LawChoiceRun):
    from ..model.laws import law_family

    return None if run.comparison.winner is None else law_family(run.comparison.winner)


def selection_rate(runs) -> float:
    """Fraction of runs whose winner is of the family the record was made with.

    Parameters
    ----------
    runs : sequence of LawChoiceRun

    Returns
    -------
    float
        In [0, 1].
    """
    runs = list(runs)
    return float(np.mean([_winner_family(r) == r.family for r in runs])) if runs else float("nan")
