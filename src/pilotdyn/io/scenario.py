"""Scenario files: the TOML description of a virtual experiment.

The schema (every field, unit and default) is documented in ``docs/scenario.md``; this
module is its only reader. Unknown keys, wrong types, NaN and non-physical values are
rejected with one sentence naming the field. Built-in scenarios (the paper's cases) live in
``pilotdyn/presets/*.toml`` and are loaded by name with :func:`load_preset`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import PilotdynError, ScenarioError
from ..model.anthropometry import ArmSegments, arm_segments
from ..model.body import BodyModel
from ..model.cockpit import Cockpit, Collective
from ..model.laws import LAW_KINDS, JointLaw
from ..model.dynamics import gravity_vector
from ..model.mechanism import GRIP_ANGLE_DEG
from ..model.model_error import ModelError
from ..model.sensors import SEGMENTS, ImuMount, default_mounts
from ..simulation.excitation import SeatExcitation
from ..simulation.measurement import NOISE_CHANNEL_SETS, MeasurementNoise
from ..simulation.vibration import VibrationTest
from ..toml_text import toml_tables, toml_value
from ..schema import (ANY, BOOLEAN, INTEGER, NUMBER, STRING, Field, Kind, Mismatch, check_value, one_of,
                     read_table, vector)

__all__ = ["Scenario", "load_scenario", "parse_scenario", "load_body_model", "parse_body_model",
           "scenario_gravity", "load_preset", "preset_names",
           "override_scenario"]


def _noise_level(value):
    if isinstance(value, str) and value in ("none", "low", "high"):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise Mismatch
    return value


def _inertia(value):
    """``inertia``: the principal moments (3 numbers) or the full matrix (3 rows of 3), kg m^2."""
    if isinstance(value, list) and len(value) == 3 and all(isinstance(v, list) for v in value):
        return _MATRIX3(value)
    return _VEC3(value)


_VEC3 = vector(3)
_MATRIX3 = vector(3, of=_VEC3)
_POSITIVE = Field(NUMBER, positive=True)

# table -> {key: Field}; docs/scenario.md
_SCHEMA = {
    "": {"name": Field(STRING, "scenario"), "description": Field(STRING, ""),
         "duration": Field(NUMBER, 30.0, positive=True, unit="s"),
         "sample_rate": Field(NUMBER, 200.0, positive=True, unit="Hz"),
         "substeps": Field(INTEGER, minimum=1), "gravity": Field(BOOLEAN, False)},
    "subject": {"sex": Field(STRING, "male"), "height": Field(NUMBER, 1.75, positive=True, unit="m"),
                "mass": Field(NUMBER, 75.0, positive=True, unit="kg")},
    "subject.segments.*": {"length": _POSITIVE, "mass": _POSITIVE, "com": Field(_VEC3),
                           "inertia": Field(Kind("3 numbers or 3 rows of 3 numbers", _inertia))},
    "arm": {"grip_offset": _POSITIVE,
            "grip_angle_deg": Field(NUMBER, GRIP_ANGLE_DEG, minimum=10.0, maximum=90.0, unit="deg")},
    "cockpit": {"shoulder": Field(_VEC3), "elbow_hint": Field(_VEC3)},
    "cockpit.collective": {"hinge": Field(_VEC3), "length": _POSITIVE, "elevation_deg": Field(NUMBER),
                           "bar_mass": _POSITIVE, "handle_mass": _POSITIVE, "handle_length": _POSITIVE,
                           "handle_radius": _POSITIVE},
    "excitation": {"axes": Field(STRING, "z"), "rms_acceleration": Field(NUMBER, 1.0),
                   "band": Field(vector(2)), "order": Field(INTEGER, 6), "ramp": Field(NUMBER, 1.0),
                   "seed": Field(INTEGER, 0), "weights": Field(_VEC3)},
    "noise": {"level": Field(Kind("none, low, high or a non-negative number", _noise_level), "none"),
              "seed": Field(INTEGER, 0, minimum=0), "cutoff": Field(NUMBER, 5.0, positive=True, unit="Hz"),
              "channels": Field(one_of(*NOISE_CHANNEL_SETS), "all")},
    "law": {"kind": Field(one_of(*LAW_KINDS), required=True), "cocontraction": Field(ANY)},
    "sensors.*": {"segment": Field(one_of(*SEGMENTS)), "offset": Field(_VEC3), "rotation_deg": Field(_VEC3)},
}
_SUBTABLES = {"": {"subject", "arm", "cockpit", "excitation", "noise", "law", "sensors", "model_error"},
              "subject": {"segments"}, "cockpit": {"collective"}}


def _read(doc: dict, path: str, schema: str | None = None, tables=None) -> dict:
    """Values of one table (``schema``: its entry in ``_SCHEMA``, default ``path``), typed and
    with defaults; unknown keys are errors."""
    return read_table(doc, path, _SCHEMA[schema or path], ScenarioError,
                      tables=_SUBTABLES.get(path, ()) if tables is None else tables)


def _given(values: dict) -> dict:
    """The keys a table sets (those whose value is not None)."""
    return {k: v for k, v in values.items() if v is not None}


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario: a body model and the test played on it.

    Attributes
    ----------
    name, description : str
    model : BodyModel
        The arm, cockpit, grasp and IMU mounts (``[subject]``, ``[arm]``, ``[cockpit]``,
        ``[sensors]``).
    test : VibrationTest
        Excitation, law, duration, sample rate, gravity and noise (``[excitation]``,
        ``[law]``, ``[noise]`` and the top-level keys).
    text : str
        The scenario's full TOML text.
    source : str
        Where it came from (file path or ``preset:NAME``).
    model_error : ModelError or None
        ``[model_error]``: how the true body of the simulation differs from ``model``, the
        nominal one (:mod:`pilotdyn.model.model_error`); None: the simulation uses ``model``.
    """

    name: str
    description: str
    model: BodyModel
    test: VibrationTest
    text: str
    source: str
    model_error: ModelError | None = None

    @property
    def true_model(self) -> BodyModel:
        """The body model the simulation uses: ``model`` with ``model_error`` applied."""
        return self.model if self.model_error is None else self.model_error.apply(self.model)

    def with_test(self, **changes) -> "Scenario":
        """A copy whose test has the given fields changed (e.g. ``duration=6.0``).

        Parameters
        ----------
        **changes
            Fields of :class:`~pilotdyn.simulation.vibration.VibrationTest`.

        Returns
        -------
        Scenario
            The stored ``text`` is kept as it is (it describes the file the scenario came from).
        """
        return replace(self, test=replace(self.test, **changes))


SUBJECT_TABLES = ("subject", "arm", "cockpit")


def parse_scenario(text: str, source: str = "<string>", base_dir=None) -> Scenario:
    """Parse and validate a scenario's TOML text.

    A top-level ``subject_file = "SUBJECT.toml"`` (written by ``pilotdyn model``; relative to
    ``base_dir``, the scenario file's folder) supplies the ``[subject]``, ``[arm]`` and
    ``[cockpit]`` tables of the placed pilot; the scenario must not set them itself. The
    scenario's stored text then carries those tables inline, so that an experiment file is
    self-contained.

    Raises
    ------
    ScenarioError
        Naming the source and the field at fault.
    """
    return _parse(text, source, base_dir, lambda doc, text: _build(doc, text, source))


def _parse(text: str, source: str, base_dir, build, follow_subject_file: bool = True):
    """``build(doc, text)`` of a TOML text, every error a :class:`ScenarioError` naming ``source``.

    The one reader of scenario-like texts (scenario, body model, overrides, gravity): the
    TOML decoded, a ``subject_file`` followed (``doc`` and ``text`` then carry its tables,
    see :func:`_with_subject_file`), then ``build`` reads the tables.
    """
    try:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"not valid TOML: {exc}") from None
        if follow_subject_file and "subject_file" in doc:
            doc, text = _with_subject_file(doc, text, base_dir)
        return build(doc, text)
    except PilotdynError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _file(path, what: str) -> tuple[str, str, Path]:
    """A scenario-like file's text, its name in messages and its folder (for a ``subject_file``)."""
    from .files import read_text

    path = Path(path)
    return read_text(path, f"{what} '{path}'", ScenarioError), str(path), path.parent


def _with_subject_file(doc: dict, text: str, base_dir):
    from .files import read_text

    name = doc.pop("subject_file")
    if not isinstance(name, str):
        raise ScenarioError(f"subject_file must be a file name, got {name!r}")
    path = Path(name) if Path(name).is_absolute() else Path(base_dir or ".") / name
    try:
        subject = tomllib.loads(read_text(path, f"subject_file '{path}'", ScenarioError))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"subject_file '{path}' is not valid TOML: {exc}") from None
    both = [t for t in SUBJECT_TABLES if t in doc]
    if both:
        raise ScenarioError(f"[{both[0]}] is set both here and by subject_file '{path}'; keep one")
    missing = [t for t in ("subject", "cockpit") if t not in subject]
    if missing:
        raise ScenarioError(f"subject_file '{path}' has no [{missing[0]}] table")
    inline = []
    for t in SUBJECT_TABLES:
        if t in subject:
            doc[t] = subject[t]
            inline.append("\n".join(toml_tables(t, subject[t])))
    lines = [("# " + ln) if ln.strip().startswith("subject_file") else ln for ln in text.splitlines()]
    text = "\n".join(lines) + f"\n\n# tables of subject_file '{path}'\n" + "\n".join(inline)
    return doc, text


def _build(doc: dict, text: str, source: str) -> Scenario:
    top = _read(doc, "")
    model = _body_model(doc)
    test = _vibration_test(doc, top)
    model_error = ModelError.from_table(doc["model_error"]) if "model_error" in doc else None
    scenario = Scenario(name=top["name"], description=top["description"], model=model, test=test,
                        text=text, source=source, model_error=model_error)
    if model_error is not None:
        scenario.true_model  # the perturbed body must be valid (positive, reachable grip)
    return scenario


def _body_model(doc: dict) -> BodyModel:
    """The ``[subject]``, ``[arm]``, ``[cockpit]`` and ``[sensors]`` tables."""
    subject = _read(doc, "subject")
    overrides = {seg: _given(_read(doc, f"subject.segments.{seg}", "subject.segments.*", ()))
                 for seg in doc.get("subject", {}).get("segments", {})}
    segments = arm_segments(subject["sex"], subject["height"], subject["mass"], overrides)
    arm = _read(doc, "arm")
    ck = _read(doc, "cockpit")
    cc = _read(doc, "cockpit.collective")
    coll_kwargs = {k: v for k, v in _given(cc).items() if k != "elevation_deg"}
    if cc["elevation_deg"] is not None:
        coll_kwargs["elevation"] = math.radians(cc["elevation_deg"])
    cockpit = Cockpit(**_given(ck), collective=Collective(**coll_kwargs))
    return BodyModel(segments=segments, cockpit=cockpit, grip_offset=arm["grip_offset"],
                     grip_angle=math.radians(arm["grip_angle_deg"]), mounts=_parse_sensors(doc, segments))


def _vibration_test(doc: dict, top: dict) -> VibrationTest:
    """The top-level keys and the ``[excitation]``, ``[law]`` and ``[noise]`` tables."""
    duration, sample_rate = top["duration"], top["sample_rate"]
    if duration * sample_rate < 10:
        raise ScenarioError(f"duration {duration} s holds fewer than 10 samples at {sample_rate} Hz")
    ex_kwargs = _given(_read(doc, "excitation"))
    if "band" in ex_kwargs:
        ex_kwargs["band"] = tuple(ex_kwargs["band"])
    if "weights" in ex_kwargs:
        ex_kwargs["weights"] = tuple(ex_kwargs["weights"])
    excitation = SeatExcitation(**ex_kwargs)
    law, cocontraction = _parse_law(doc)
    if top["gravity"] and np.any(law.preload != 0.0):
        # the simulator imposes the preload that holds the initial posture under gravity
        # (model.dynamics.imposed_law): a given m0 would be replaced without a word
        raise ScenarioError("law m0 is given with gravity = true: the simulation imposes the preload "
                            "that holds the initial posture in equilibrium and would replace it; "
                            "remove the m0 values (or set gravity = false)")
    noise = _read(doc, "noise")
    return VibrationTest(excitation=excitation, law=law, duration=duration, sample_rate=sample_rate,
                         substeps=top["substeps"], gravity=gravity_vector(top["gravity"]),
                         noise=MeasurementNoise(level=noise["level"], seed=noise["seed"], cutoff=noise["cutoff"],
                                                channels=noise["channels"]),
                         cocontraction=cocontraction)


def _parse_cocontraction(node) -> np.ndarray:
    """``[law] cocontraction = { shoulder = [x, y, z], elbow = z, wrist = [x, y] }`` (N m) as (6,)."""
    from ..model.laws import JOINT_COORDINATES

    if not isinstance(node, dict):
        raise ScenarioError("law.cocontraction must be a table { shoulder = [...], elbow = ..., wrist = [...] }")
    out = np.zeros(6)
    for joint, value in node.items():
        if joint not in JOINT_COORDINATES:
            raise ScenarioError(f"law.cocontraction.{joint} is not a joint (wrist, elbow, shoulder)")
        axes, idx = JOINT_COORDINATES[joint]
        vals = value if isinstance(value, list) else [value]
        if len(vals) != len(axes) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in vals):
            raise ScenarioError(f"law.cocontraction.{joint} must be {len(axes)} number(s) (N m, axes "
                                f"{', '.join(axes)}), got {value!r}")
        if not np.all(np.isfinite(vals)):
            raise ScenarioError(f"law.cocontraction.{joint} is not finite")
        out[list(idx)] = vals
    return out


def _parse_law(doc: dict):
    """The ``[law]`` table: its ``kind``, a joint table per joint, an optional ``cocontraction``."""
    if "law" not in doc:
        raise ScenarioError("the [law] table is missing")
    node = doc["law"] if isinstance(doc["law"], dict) else {}   # not a table: _read says so
    table = {k: v for k, v in node.items() if k not in _SCHEMA["law"]}
    law = _read(doc, "law", tables=table)   # each joint's parameters: JointLaw.from_table
    cocontraction = _parse_cocontraction(law["cocontraction"]) if law["cocontraction"] is not None else None
    return JointLaw.from_table(law["kind"], table), cocontraction


def _parse_sensors(doc: dict, segments: ArmSegments) -> tuple:
    """The ``[sensors.upper_arm]`` and ``[sensors.forearm]`` tables, over the default mounts."""
    defaults = {m.name: m for m in default_mounts(segments.upper_arm.length, segments.forearm.length)}
    read_table(doc, "sensors", {}, ScenarioError, tables=defaults)
    mounts = []
    for name, base in defaults.items():
        given = _given(_read(doc, f"sensors.{name}", "sensors.*", ()))
        rotation = np.radians(given["rotation_deg"]) if "rotation_deg" in given else base.rotation
        mounts.append(ImuMount(name=name, segment=given.get("segment", base.segment),
                               offset=given.get("offset", base.offset), rotation=rotation))
    return tuple(mounts)


def load_scenario(path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        The scenario TOML, UTF-8 (schema: ``docs/scenario.md``); a ``subject_file`` in it
        is relative to its folder.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If the file cannot be read or a field is at fault (naming the file and the field).
    """
    return parse_scenario(*_file(path, "scenario"))


# keys a body-model file may hold besides the model's own tables: a scenario's test keys and
# tables (not read) and SUBJECT.toml's whole-pilot [pilot] table (not read)
_BODY_FILE_TOP = {key: Field(ANY) for key in _SCHEMA[""]}
_BODY_FILE_TABLES = {"subject", "arm", "cockpit", "sensors", "excitation", "noise", "law", "pilot", "model_error"}


def parse_body_model(text: str, source: str = "<string>", base_dir=None) -> BodyModel:
    """Parse the body model of a scenario or SUBJECT.toml text.

    Reads ``[subject]``, ``[arm]``, ``[cockpit]`` and ``[sensors]`` (schema:
    ``docs/scenario.md``; a ``subject_file`` is followed as in :func:`parse_scenario`). The
    test's keys and tables (``duration``, ``[law]``, ``[excitation]``, ``[noise]``...) and a
    SUBJECT file's ``[pilot]`` table may be present and are not read; a measured
    experiment's stored scenario (``pilotdyn import``) has only the model's tables.

    Parameters
    ----------
    text : str
        TOML text.
    source : str
        Named in error messages.
    base_dir : str or os.PathLike, optional
        Folder a relative ``subject_file`` is taken from (default: the current folder).

    Returns
    -------
    BodyModel

    Raises
    ------
    ScenarioError
        Naming the source and the field at fault (any other top-level key or table is one).
    """
    def build(doc, _):
        read_table(doc, "", _BODY_FILE_TOP, ScenarioError, tables=_BODY_FILE_TABLES)
        return _body_model(doc)

    return _parse(text, source, base_dir, build)


def load_body_model(path) -> BodyModel:
    """Read the body model of a scenario file or a SUBJECT.toml (``pilotdyn model``).

    Parameters
    ----------
    path : str or os.PathLike
        A scenario TOML or SUBJECT.toml, UTF-8 (:func:`parse_body_model`); a ``subject_file``
        in it is relative to its folder.

    Returns
    -------
    BodyModel

    Raises
    ------
    ScenarioError
        If the file cannot be read or a field is at fault (naming the file and the field).
    """
    return parse_body_model(*_file(path, "body model"))


def scenario_gravity(text: str, source: str = "<string>") -> np.ndarray:
    """The gravity a scenario text declares (top-level ``gravity``, default off).

    Parameters
    ----------
    text : str
        A scenario's TOML text, e.g. the one stored in an experiment file.
    source : str
        Named in error messages.

    Returns
    -------
    ndarray of shape (3,)
        m/s^2, world frame (:func:`pilotdyn.model.dynamics.gravity_vector`).

    Raises
    ------
    ScenarioError
        If the text is not TOML or ``gravity`` is not true or false.
    """
    def build(doc, _):
        return gravity_vector(check_value("gravity", doc.get("gravity", False), _SCHEMA[""]["gravity"],
                                          ScenarioError))

    return _parse(text, source, None, build, follow_subject_file=False)


def preset_names() -> tuple[str, ...]:
    """Names of the built-in scenarios."""
    files = resources.files("pilotdyn") / "presets"
    return tuple(sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml")))


def load_preset(name: str) -> Scenario:
    """A built-in scenario (``table5``, ``table6``, ...).

    Parameters
    ----------
    name : str
        One of :func:`preset_names` (``table5``, ``table6``, ``table9``, ``table11``,
        ``table12``, ``table12-xyz``).

    Returns
    -------
    Scenario
        Its ``source`` is ``preset:<name>``.

    Raises
    ------
    ScenarioError
        If there is no such preset.
    """
    names = preset_names()
    if name not in names:
        raise ScenarioError(f"unknown preset {name!r}; built-in presets: {', '.join(names)}")
    text = (resources.files("pilotdyn") / "presets" / f"{name}.toml").read_text(encoding="utf-8")
    return parse_scenario(text, f"preset:{name}")


def override_scenario(text: str, overrides: dict, source: str = "<string>", base_dir=None) -> Scenario:
    """A scenario with some of its fields replaced, by dotted keys (``pilotdyn study``).

    Parameters
    ----------
    text : str
        The base scenario's TOML text (a ``subject_file`` in it is relative to ``base_dir``).
    overrides : dict of str to object
        ``{"subject.height": 1.55, "noise.level": "high", "law.wrist.k": 80.0, ...}``: each
        key a field of ``docs/scenario.md``, sections joined by dots; the value replaces the
        base's (or sets it).
    source : str
        Names the scenario in messages.
    base_dir : str or Path, optional

    Returns
    -------
    Scenario
        Validated as any scenario; its ``text`` is the whole modified scenario (subject file
        inlined), so that it alone rebuilds the scenario.

    Raises
    ------
    ScenarioError
        Naming ``source`` and the key at fault (unknown field, wrong type, ...).
    """
    def build(doc, _):
        for key, value in overrides.items():
            node, parts = doc, key.split(".")
            for i, part in enumerate(parts[:-1]):
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    raise ScenarioError(f"{'.'.join(parts[:i + 1])} is not a table (key {key!r})")
            node[parts[-1]] = value
        flat = [f"{k} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
        tables = ["\n".join(toml_tables(k, v)) for k, v in doc.items() if isinstance(v, dict)]
        return _build(doc, "\n".join(flat) + "\n\n" + "\n".join(tables), source)

    return _parse(text, source, base_dir, build)
