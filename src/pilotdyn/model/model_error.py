"""A deliberate error of the body model: the true subject of a simulation differs from the
nominal model its record is identified with (``[model_error]``, ``docs/scenario.md``).

The nominal body model is the scenario's ``[subject]``, ``[arm]`` and ``[cockpit]``; the
true one, which the simulation uses, is the nominal one with

* per-segment scale factors on the **mass**, the **centre of mass** (its distance from the
  proximal joint centre, i.e. the whole com vector) and the **inertia** (the 3x3 tensor about
  the centre of mass) of ``upper_arm``, ``forearm`` and ``hand``, each factor independent of
  the others (a mass factor does not scale the inertia);
* or factors drawn per segment and quantity with ``seed`` and ``spread`` (relative):
  ``distribution = "uniform"`` (the default) draws ``1 + U(-spread, +spread)``, ``"normal"``
  draws ``1 + N(0, spread)``, in the order upper_arm, forearm, hand x mass, com, inertia;
  an explicit factor replaces the drawn one;
* ``collective = { mass = f }``: both masses of the collective (lever tube and grip head)
  scaled by ``f``, so its inertia about the hinge scales by ``f`` too;
* ``shoulder = [dx, dy, dz]`` (m, seat frame): the true shoulder centre moved by that much;
* ``grip_offset = d`` (m): the true grip point on the hand moved by ``d`` along the hand;
* ``gravity = g`` (m/s^2): the magnitude of the gravity the simulation uses (the file's
  ``gravity`` attribute stays the nominal one, as a file made elsewhere with 9.81 would).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ScenarioError
from .anthropometry import ArmSegments, Segment

__all__ = ["ModelError", "ARM_SEGMENTS", "QUANTITIES", "scale_segments"]

ARM_SEGMENTS = ("upper_arm", "forearm", "hand")
QUANTITIES = ("mass", "com", "inertia")
DISTRIBUTIONS = ("uniform", "normal")


def scale_segments(segments: ArmSegments, factors: dict) -> ArmSegments:
    """The arm's segments with their mass, centre of mass and inertia scaled.

    Parameters
    ----------
    segments : ArmSegments
    factors : dict
        ``{segment: {"mass": f, "com": f, "inertia": f}}`` (missing: 1).

    Returns
    -------
    ArmSegments
        Lengths unchanged; each quantity multiplied by its own factor.
    """
    new = {}
    for name in ARM_SEGMENTS:
        seg: Segment = getattr(segments, name)
        f = factors.get(name, {})
        new[name] = replace(seg, mass=seg.mass * f.get("mass", 1.0), com=seg.com * f.get("com", 1.0),
                            inertia=seg.inertia * f.get("inertia", 1.0),
                            source=seg.source + (", scaled" if f else ""))
    return replace(segments, **new)


@dataclass(frozen=True)
class ModelError:
    """How the true body of a simulation differs from the nominal one (module docstring).

    Attributes
    ----------
    factors : dict
        ``{segment: {quantity: factor}}`` given explicitly (segments of :data:`ARM_SEGMENTS`,
        quantities of :data:`QUANTITIES`; ``collective``: ``mass`` only).
    seed : int or None
        Seed of the drawn factors (None: none drawn).
    spread : float
        Relative spread of the drawn factors.
    distribution : str
        ``uniform`` (``1 + U(-spread, spread)``) or ``normal`` (``1 + N(0, spread)``).
    shoulder : ndarray of shape (3,)
        m, seat frame: true shoulder centre minus the nominal one.
    grip_offset : float
        m: true grip offset minus the nominal one.
    gravity : float or None
        m/s^2: the true gravity magnitude (None: the nominal one).
    """

    factors: dict
    seed: int | None = None
    spread: float = 0.0
    distribution: str = "uniform"
    shoulder: np.ndarray = (0.0, 0.0, 0.0)
    grip_offset: float = 0.0
    gravity: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "shoulder", np.asarray(self.shoulder, dtype=float).reshape(3))

    @classmethod
    def from_table(cls, table: dict) -> "ModelError":
        """Read and check a ``[model_error]`` table.

        Parameters
        ----------
        table : dict
            The TOML table (module docstring for its keys).

        Returns
        -------
        ModelError

        Raises
        ------
        ScenarioError
            In one sentence naming the key at fault (``model_error.forearm.mass``...).
        """
        if not isinstance(table, dict):
            raise ScenarioError("model_error must be a table")
        factors, kw = {}, {}

        def number(where, value, low=None):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ScenarioError(f"{where} must be a finite number, got {value!r}")
            if low is not None and value <= low:
                raise ScenarioError(f"{where} must be greater than {low:g}, got {value!r}")
            return float(value)

        for key, value in table.items():
            where = f"model_error.{key}"
            if key in ARM_SEGMENTS or key == "collective":
                if not isinstance(value, dict):
                    raise ScenarioError(f"{where} must be a table of factors, e.g. {{ mass = 1.02 }}")
                allowed = QUANTITIES if key in ARM_SEGMENTS else ("mass",)
                f = {}
                for q, v in value.items():
                    if q not in allowed:
                        raise ScenarioError(f"unknown field '{where}.{q}' (factors: {', '.join(allowed)})")
                    f[q] = number(f"{where}.{q}", v, 0.0)
                factors[key] = f
            elif key == "seed":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ScenarioError(f"{where} must be an integer >= 0, got {value!r}")
                kw["seed"] = value
            elif key == "spread":
                kw["spread"] = number(where, value)
                if not 0.0 <= kw["spread"] < 0.5:
                    raise ScenarioError(f"{where} must be within 0 and 0.5 (relative), got {value!r}")
            elif key == "distribution":
                if value not in DISTRIBUTIONS:
                    raise ScenarioError(f"{where} must be one of {', '.join(DISTRIBUTIONS)}, got {value!r}")
                kw["distribution"] = value
            elif key == "shoulder":
                if not isinstance(value, list) or len(value) != 3:
                    raise ScenarioError(f"{where} must be a list of 3 numbers (m), got {value!r}")
                kw["shoulder"] = [number(f"{where}[{i}]", v) for i, v in enumerate(value)]
            elif key == "grip_offset":
                kw["grip_offset"] = number(where, value)
            elif key == "gravity":
                kw["gravity"] = number(where, value, 0.0)
            else:
                raise ScenarioError(f"unknown field {where!r}")
        if ("spread" in kw or "distribution" in kw) and "seed" not in kw:
            raise ScenarioError("model_error.spread needs model_error.seed (the draw's seed)")
        if "seed" in kw and "spread" not in kw:
            raise ScenarioError("model_error.seed needs model_error.spread (relative, e.g. 0.10)")
        return cls(factors=factors, **kw)

    def applied_factors(self) -> dict:
        """The factors applied: drawn ones (seed, spread) replaced by explicit ones.

        Returns
        -------
        dict
            ``{segment: {quantity: factor}}`` for every arm segment and quantity, and
            ``collective: {mass: f}``.
        """
        out = {s: {q: 1.0 for q in QUANTITIES} for s in ARM_SEGMENTS}
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
            shape = (len(ARM_SEGMENTS), len(QUANTITIES))
            if self.distribution == "uniform":
                draw = 1.0 + rng.uniform(-self.spread, self.spread, shape)
            else:
                draw = 1.0 + rng.normal(0.0, self.spread, shape)
            for i, s in enumerate(ARM_SEGMENTS):
                for j, q in enumerate(QUANTITIES):
                    out[s][q] = float(draw[i, j])
        for s, f in self.factors.items():
            out.setdefault(s, {}).update(f)
        out.setdefault("collective", {"mass": 1.0})
        return out

    def apply(self, body):
        """The true body model.

        Parameters
        ----------
        body : pilotdyn.model.body.BodyModel
            The nominal one.

        Returns
        -------
        BodyModel
            Segments scaled, collective masses scaled, shoulder moved, grip offset changed;
            the sensor mountings are the nominal ones (they are measured on the subject).
        """
        f = self.applied_factors()
        segments = scale_segments(body.segments, f)
        ck = body.cockpit
        cf = f["collective"]["mass"]
        coll = replace(ck.collective, bar_mass=ck.collective.bar_mass * cf,
                       handle_mass=ck.collective.handle_mass * cf)
        cockpit = replace(ck, shoulder=ck.shoulder + self.shoulder, collective=coll)
        grip = body.grip_offset
        if grip is None and f["hand"]["com"] != 1.0:
            # the default grip point is the hand's centre of mass: keep the nominal one, so that a
            # com factor changes the inertia only (the grip point is model_error.grip_offset's)
            grip = float(body.segments.hand.com[0])
        if self.grip_offset:
            base = grip if grip is not None else float(body.segments.hand.com[0])
            grip = base + self.grip_offset
            if grip <= 0.0:
                raise ScenarioError(f"model_error.grip_offset makes the grip offset {grip:g} m, not positive")
        return replace(body, segments=segments, cockpit=cockpit, grip_offset=grip)

    def true_gravity(self, nominal: np.ndarray) -> np.ndarray:
        """The gravity vector the simulation uses, shape (3,), m/s^2, world frame.

        Parameters
        ----------
        nominal : ndarray of shape (3,)
            m/s^2, the scenario's.
        """
        g = np.asarray(nominal, dtype=float)
        n = np.linalg.norm(g)
        if self.gravity is None or n == 0.0:
            return g.copy()
        return g * (self.gravity / n)

    def record(self, nominal, true) -> dict:
        """What the truth group records (JSON-able): the factors applied, the draw and both
        bodies' segments (mass kg, com m, inertia kg m^2), collective masses and shoulder.

        Parameters
        ----------
        nominal, true : pilotdyn.model.body.BodyModel
        """
        def body_dict(b):
            d = {s: {"mass": float(getattr(b.segments, s).mass),
                     "com": [float(x) for x in getattr(b.segments, s).com],
                     "inertia": [[float(x) for x in row] for row in getattr(b.segments, s).inertia]}
                 for s in ARM_SEGMENTS}
            d["collective"] = {"bar_mass": float(b.cockpit.collective.bar_mass),
                               "handle_mass": float(b.cockpit.collective.handle_mass)}
            d["shoulder"] = [float(x) for x in b.cockpit.shoulder]
            d["grip_offset"] = None if b.grip_offset is None else float(b.grip_offset)
            return d

        return {"factors": self.applied_factors(), "seed": self.seed, "spread": self.spread,
                "distribution": self.distribution, "shoulder": [float(x) for x in self.shoulder],
                "grip_offset": self.grip_offset, "gravity": self.gravity,
                "nominal": body_dict(nominal), "true": body_dict(true)}
