"""One checker for the tables of the TOML files pilotdyn reads.

The scenario file (:mod:`pilotdyn.io.scenario`, ``docs/scenario.md``), the import metadata
(:mod:`pilotdyn.io.importer`, ``docs/import.md``), the study file
(:mod:`pilotdyn.studies.study`, ``docs/study.md``) and the rig's imperfections
(:func:`pilotdyn.simulation.sensor_errors.imperfections_from_mapping`, ``docs/measured.md``)
describe each of their tables as a mapping of key names to :class:`Field` specs and read it
with :func:`read_table`: the value's type (a :class:`Kind`), its range, whether it is
required, its default, and which keys the table may hold. A value at fault is one sentence
naming the file and the dotted key, raised as the reader's own error class::

    s.toml: field subject.mass must be positive, got -60.0
    metadata 'meta.toml': unknown field 'seat.sign' (known: file, time_offset, axes, remove_gravity)

The module depends on the standard library only, so that every stage of the pipeline may
use it (like :mod:`pilotdyn.checks`) without reaching into another.

A value is checked in two steps: its kind (type and form, e.g. "a list of 3 finite numbers"),
then the field's range (``positive``, ``minimum``, ``maximum``, ``below``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass

__all__ = ["Mismatch", "Kind", "Field", "ANY", "NUMBER", "INTEGER", "BOOLEAN", "STRING", "vector",
           "one_of", "literal_or", "read_table", "check_value"]


class Mismatch(Exception):
    """A value is not of a kind (raised by a :class:`Kind`'s conversion).

    Parameters
    ----------
    expected : str, optional
        What the value should be, completing "must be ..." (e.g. ``"a finite number"``);
        None: the expectation of the kind that raised it.
    index : str
        Where in the value the fault is (``"[1]"``: its second element); empty: the value.
    value : object, optional
        The part of the value at fault (with ``index``).
    """

    def __init__(self, expected: str | None = None, index: str = "", value=None):
        super().__init__(expected)
        self.expected = expected
        self.index = index
        self.value = value


@dataclass(frozen=True)
class Kind:
    """A type of value: what it must be, and how it is converted.

    Attributes
    ----------
    expected : str
        Completes "must be ..." in messages (``"a finite number"``, ``"true or false"``).
    convert : callable
        ``convert(value) -> value``: the value converted (``int`` to ``float`` for a
        number, a list of floats for a vector); raises :class:`Mismatch` when it is not of
        the kind (without arguments for this kind's own ``expected``).
    """

    expected: str
    convert: Callable[[object], object]

    def __call__(self, value):
        """The value converted; :class:`Mismatch` (with ``expected`` and ``value``) if not of the kind."""
        try:
            return self.convert(value)
        except Mismatch as exc:
            if exc.index:            # an element at fault: already named
                raise
            raise Mismatch(exc.expected or self.expected, "", value) from None


def _anything(value):
    return value


def _number(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise Mismatch
    return float(value)


def _integer(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise Mismatch
    return value


def _boolean(value) -> bool:
    if not isinstance(value, bool):
        raise Mismatch
    return value


def _string(value) -> str:
    if not isinstance(value, str):
        raise Mismatch
    return value


#: Any value, unchecked (a key that is allowed and read elsewhere).
ANY = Kind("anything", _anything)
#: A finite number (``int`` or ``float``, not a boolean), converted to ``float``.
NUMBER = Kind("a finite number", _number)
#: An integer (not a boolean).
INTEGER = Kind("an integer", _integer)
#: ``true`` or ``false``.
BOOLEAN = Kind("true or false", _boolean)
#: A string.
STRING = Kind("a string", _string)


def vector(n: int, of: Kind = NUMBER) -> Kind:
    """A list of ``n`` values of a kind.

    Parameters
    ----------
    n : int
        The list's length.
    of : Kind
        The elements' kind (default: finite numbers, converted to ``float``).

    Returns
    -------
    Kind
        Converts to a list of the converted elements; an element at fault is named by its
        index (``field cockpit.shoulder[1] must be a finite number, got 'a'``).
    """
    expected = f"a list of {n} {'finite numbers' if of is NUMBER else 'values, each ' + of.expected}"

    def convert(value):
        if not isinstance(value, list) or len(value) != n:
            raise Mismatch
        out = []
        for i, element in enumerate(value):
            try:
                out.append(of(element))
            except Mismatch as exc:
                raise Mismatch(exc.expected, f"[{i}]{exc.index}", exc.value) from None
        return out

    return Kind(expected, convert)


def one_of(*values, of: Kind | None = None, ignore_case: bool = False) -> Kind:
    """One of the given values.

    Parameters
    ----------
    *values : str or float
        The values allowed.
    of : Kind, optional
        Converts the value before it is compared (``one_of(1.0, -1.0, of=NUMBER)``).
    ignore_case : bool
        Strings compare regardless of case.

    Returns
    -------
    Kind
        Gives back the value as written (converted by ``of``, when given); messages read
        ``must be one of ENU, NWU, NED``.
    """
    expected = "one of " + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)
    folded = {v.upper() if ignore_case and isinstance(v, str) else v for v in values}

    def convert(value):
        if of is not None:
            try:
                value = of(value)
            except Mismatch:
                raise Mismatch from None
        key = value.upper() if ignore_case and isinstance(value, str) else value
        if isinstance(key, bool) or not isinstance(key, (str, int, float)) or key not in folded:
            raise Mismatch
        return value

    return Kind(expected, convert)


def literal_or(kind: Kind, *words: str, unit: str = "") -> Kind:
    """One of the given words or a value of another kind.

    Parameters
    ----------
    kind : Kind
        The kind of a value that is not one of the words (e.g. :data:`NUMBER`).
    *words : str
        The words allowed (``"estimate"``, ``"none"``).
    unit : str
        The unit of a ``kind`` value, named in messages.

    Returns
    -------
    Kind
        A word as it is, else the value converted by ``kind``; messages read
        ``must be "estimate" or a finite number (deg)``.
    """
    expected = (", ".join(f'"{w}"' for w in words) + f" or {kind.expected}"
                + (f" ({unit})" if unit else ""))

    def convert(value):
        if isinstance(value, str) and value in words:
            return value
        try:
            return kind(value)
        except Mismatch:
            raise Mismatch from None

    return Kind(expected, convert)


@dataclass(frozen=True)
class Field:
    """One key of a table: its kind, default and range.

    Attributes
    ----------
    kind : Kind
    default : object
        The value when the key is absent (a list default is copied); None: absent is None.
    required : bool
        Absent is an error (``field seat.file is missing``).
    positive : bool
        The value must be > 0.
    minimum, maximum : float, optional
        Inclusive bounds.
    below : float, optional
        Exclusive upper bound.
    unit : str
        Named after the bounds in messages (``within 10 and 90 deg``).
    """

    kind: Kind
    default: object = None
    required: bool = False
    positive: bool = False
    minimum: float | None = None
    maximum: float | None = None
    below: float | None = None
    unit: str = ""

    def in_range(self, value) -> bool:
        """Whether a value of the kind is within the field's bounds."""
        return not ((self.positive and value <= 0) or (self.minimum is not None and value < self.minimum)
                    or (self.maximum is not None and value > self.maximum)
                    or (self.below is not None and value >= self.below))

    def range_text(self) -> str:
        """The bounds in words (``"positive"``, ``"within 10 and 90 deg"``, ``"at least 1"``)."""
        unit = f" {self.unit}" if self.unit else ""
        parts = ["positive"] if self.positive else []
        if self.minimum is not None and self.maximum is not None:
            parts.append(f"within {self.minimum:g} and {self.maximum:g}{unit}")
        elif self.minimum is not None:
            parts.append(f"at least {self.minimum:g}{unit}")
        elif self.maximum is not None:
            parts.append(f"at most {self.maximum:g}{unit}")
        if self.below is not None:
            parts.append(f"below {self.below:g}{unit}")
        return " and ".join(parts)


def _prefix(source: str | None) -> str:
    return f"{source}: " if source else ""


def check_value(where: str, value, field: Field, error: type[Exception], source: str | None = None):
    """One value checked against its field: converted, or ``error`` naming ``where``.

    Parameters
    ----------
    where : str
        The dotted key (``"subject.mass"``).
    value : object
        As read from the TOML.
    field : Field
    error : type of Exception
        The reader's error class (:class:`~pilotdyn.errors.ScenarioError`, ...).
    source : str, optional
        Names the file at the start of the message (``"metadata 'm.toml'"``).

    Returns
    -------
    object
        The converted value (``float`` for a number, ...).

    Raises
    ------
    error
        ``field WHERE must be EXPECTED, got VALUE`` (the kind or the range at fault).
    """
    try:
        converted = field.kind(value)
    except Mismatch as exc:
        raise error(f"{_prefix(source)}field {where}{exc.index} must be {exc.expected}, "
                    f"got {exc.value!r}") from None
    if (isinstance(converted, (int, float)) and not isinstance(converted, bool)
            and not field.in_range(converted)):
        raise error(f"{_prefix(source)}field {where} must be {field.range_text()}, got {value!r}")
    return converted


def _node(doc: Mapping, path: str, error, source) -> Mapping:
    """The table at a dotted path of a document (an absent one is empty)."""
    node = doc
    parts = path.split(".") if path else []
    for i, part in enumerate(parts):
        node = node.get(part, {})
        if not isinstance(node, Mapping):
            raise error(f"{_prefix(source)}field {'.'.join(parts[:i + 1])} must be a table")
    return node


def read_table(doc: Mapping, path: str, fields: Mapping[str, Field], error: type[Exception], *,
               source: str | None = None, tables: Collection[str] = ()) -> dict:
    """The values of one table, checked, converted and with their defaults.

    Parameters
    ----------
    doc : mapping
        The parsed TOML document (or a table of it).
    path : str
        Dotted path of the table in ``doc`` (``"cockpit.collective"``; ``""``: ``doc``
        itself); an absent table is empty.
    fields : mapping of str to Field
        The table's keys.
    error : type of Exception
        The reader's error class.
    source : str, optional
        Names the file at the start of each message.
    tables : collection of str
        Further keys the table may hold, each a sub-table read elsewhere (only checked to
        be tables).

    Returns
    -------
    dict
        Every key of ``fields``: the converted value, or the default when absent; the keys
        of ``tables`` are not in it.

    Raises
    ------
    error
        Naming the file and the dotted key: a key that is neither a field nor a sub-table
        (``unknown field 'seat.sign' (known: ...)``), a value of the wrong kind or out of
        range, a required field absent, a sub-table that is not a table.
    """
    node = _node(doc, path, error, source)
    out = {}
    for key, value in node.items():
        where = f"{path}.{key}" if path else key
        if key in fields:
            out[key] = check_value(where, value, fields[key], error, source)
        elif key in tables:
            if not isinstance(value, Mapping):
                raise error(f"{_prefix(source)}field {where} must be a table")
        else:
            known = ", ".join([*fields, *sorted(t for t in tables if t not in fields)])
            raise error(f"{_prefix(source)}unknown field {where!r} (known: {known})")
    for key, spec in fields.items():
        if key not in out:
            if spec.required:
                where = f"{path}.{key}" if path else key
                raise error(f"{_prefix(source)}field {where} is missing")
            out[key] = list(spec.default) if isinstance(spec.default, list) else spec.default
    return out
