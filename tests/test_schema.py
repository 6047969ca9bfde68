"""The one checker of the TOML tables (scenario, import metadata, study): kinds, ranges, keys."""

import math

import pytest

from pilotdyn.errors import PilotdynError
from pilotdyn.schema import (BOOLEAN, INTEGER, NUMBER, STRING, Field, check_value, literal_or, one_of,
                             read_table, vector)


class _Error(PilotdynError):
    pass


FIELDS = {"mass": Field(NUMBER, 75.0, positive=True, unit="kg"),
          "angle": Field(NUMBER, 30.0, minimum=10.0, maximum=90.0, unit="deg"),
          "crossover": Field(NUMBER, 0.05, positive=True, below=100.0, unit="Hz"),
          "order": Field(INTEGER, minimum=1), "on": Field(BOOLEAN, False), "name": Field(STRING, required=True),
          "offset": Field(vector(3), [0.0, 0.0, 0.0]), "frame": Field(one_of("ENU", "NWU", ignore_case=True)),
          "heading": Field(literal_or(NUMBER, "estimate", unit="deg"), "estimate"),
          "sign": Field(one_of(1.0, -1.0, of=NUMBER), 1.0)}


def _read(table: dict, **kw):
    return read_table({"a": {"b": table}}, "a.b", FIELDS, _Error, source="f.toml", tables=("sub",), **kw)


def test_values_are_converted_and_defaults_filled():
    out = _read({"name": "x", "mass": 60, "order": 2, "frame": "enu", "heading": 12, "sign": -1,
                 "offset": [1, 2, 3], "sub": {"anything": 1}})
    assert out == {"mass": 60.0, "angle": 30.0, "crossover": 0.05, "order": 2, "on": False, "name": "x",
                   "offset": [1.0, 2.0, 3.0], "frame": "enu", "heading": 12.0, "sign": -1.0}
    assert isinstance(out["mass"], float) and isinstance(out["sign"], float)
    assert "sub" not in out
    # a list default is copied: changing one table's value leaves the next table's default alone
    first = _read({"name": "x"})
    first["offset"].append(9.0)
    assert _read({"name": "x"})["offset"] == [0.0, 0.0, 0.0]
    assert _read({"name": "x"})["heading"] == "estimate"


@pytest.mark.parametrize("table, message", [
    ({"name": "x", "mas": 1.0}, "f.toml: unknown field 'a.b.mas' (known: mass, angle, crossover, order, on, "
                                "name, offset, frame, heading, sign, sub)"),
    ({}, "f.toml: field a.b.name is missing"),
    ({"name": 3}, "f.toml: field a.b.name must be a string, got 3"),
    ({"name": "x", "mass": True}, "f.toml: field a.b.mass must be a finite number, got True"),
    ({"name": "x", "mass": math.nan}, "f.toml: field a.b.mass must be a finite number, got nan"),
    ({"name": "x", "mass": 0}, "f.toml: field a.b.mass must be positive, got 0"),
    ({"name": "x", "angle": 95}, "f.toml: field a.b.angle must be within 10 and 90 deg, got 95"),
    ({"name": "x", "angle": 9.5}, "f.toml: field a.b.angle must be within 10 and 90 deg, got 9.5"),
    ({"name": "x", "crossover": 100.0}, "f.toml: field a.b.crossover must be positive and below 100 Hz, got 100.0"),
    ({"name": "x", "order": 0}, "f.toml: field a.b.order must be at least 1, got 0"),
    ({"name": "x", "order": 2.0}, "f.toml: field a.b.order must be an integer, got 2.0"),
    ({"name": "x", "on": 1}, "f.toml: field a.b.on must be true or false, got 1"),
    ({"name": "x", "offset": [1.0, 2.0]}, "f.toml: field a.b.offset must be a list of 3 finite numbers, got [1.0, 2.0]"),
    ({"name": "x", "offset": [1.0, "y", 2.0]}, "f.toml: field a.b.offset[1] must be a finite number, got 'y'"),
    ({"name": "x", "frame": "NED"}, "f.toml: field a.b.frame must be one of ENU, NWU, got 'NED'"),
    ({"name": "x", "heading": "north"}, 'f.toml: field a.b.heading must be "estimate" or a finite number (deg), '
                                        "got 'north'"),
    ({"name": "x", "sign": 2}, "f.toml: field a.b.sign must be one of 1, -1, got 2"),
    ({"name": "x", "sub": 3}, "f.toml: field a.b.sub must be a table"),
])
def test_each_fault_is_one_sentence_naming_file_and_dotted_key(table, message):
    with pytest.raises(_Error) as info:
        _read(table)
    assert str(info.value) == message


def test_a_path_through_a_value_that_is_not_a_table():
    with pytest.raises(_Error, match=r"^field a must be a table$"):
        read_table({"a": 3}, "a.b", FIELDS, _Error)
    assert read_table({}, "a.b", {"x": Field(NUMBER, 1.0)}, _Error) == {"x": 1.0}   # absent: empty


def test_nested_vectors_name_row_and_column():
    rows = Field(vector(2, of=vector(2)))
    assert check_value("m", [[1, 2], [3, 4]], rows, _Error) == [[1.0, 2.0], [3.0, 4.0]]
    with pytest.raises(_Error, match=r"^field m\[1\]\[0\] must be a finite number, got 'x'$"):
        check_value("m", [[1, 2], ["x", 4]], rows, _Error)
    with pytest.raises(_Error, match=r"^field m\[0\] must be a list of 2 finite numbers, got \[1\]$"):
        check_value("m", [[1], [3, 4]], rows, _Error)
