"""scenarios.toml: reading built-ins and files, dotted keys, one-line errors."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError

from scenarios import toml


class _Bad(ValueError):
    pass


def test_builtin_names_list_the_toml_files_of_a_folder():
    assert "paper-fig5" in toml.builtin_names("builtin")
    assert "fleet-stress" in toml.builtin_names("builtin/sweeps")
    assert toml.builtin_names("no/such/folder") == []


def test_read_toml_reads_a_builtin_or_a_file_and_names_it(tmp_path: Path):
    data, label, where = toml.read_toml("paper-fig5", "builtin", "scenario", _Bad)
    assert label == "paper-fig5" and where is None and data["name"] == "paper-fig5"
    f = tmp_path / "x.toml"
    f.write_text('name = "x"\n[a]\nb = 1\n')
    data, label, where = toml.read_toml(f, "builtin", "scenario", _Bad)
    assert data == {"name": "x", "a": {"b": 1}} and label == str(f) and where == tmp_path


def test_read_toml_errors_are_one_line_of_the_callers_type(tmp_path: Path):
    with pytest.raises(_Bad, match=r"^scenario 'nope': not a built-in name \(.*\) nor an"):
        toml.read_toml("nope", "builtin", "scenario", _Bad)
    f = tmp_path / "bad.toml"
    f.write_text("a = [1,\n")
    with pytest.raises(_Bad, match="invalid TOML") as err:
        toml.read_toml(f, "builtin", "scenario", _Bad)
    assert str(err.value).startswith(f"{f}: invalid TOML: ") and "\n" not in str(err.value)


def test_set_path_copies_only_the_path_and_creates_tables():
    shared = {"keep": [1, 2]}
    base = {"a": {"x": 0}, "shared": shared, "faults": [{"start": 1.0}, {"start": 2.0}]}
    out = toml.set_path(base, ["a", "b", "c"], 5, "a.b.c")
    assert out == {**base, "a": {"x": 0, "b": {"c": 5}}}
    assert base["a"] == {"x": 0}  # not changed
    assert out["shared"] is shared  # off the path: shared, not copied
    out = toml.set_path(base, ["faults", "1", "start"], 3.0, "faults.1.start")
    assert out["faults"] == [{"start": 1.0}, {"start": 3.0}] and base["faults"][1]["start"] == 2.0
    value = [1, 2]
    out = toml.set_path({}, ["v"], value, "v")
    value.append(3)
    assert out == {"v": [1, 2]}  # the value is copied too


@pytest.mark.parametrize(
    ("parts", "message"),
    [
        (["faults", "5", "start"], "faults.5.start: no list item faults.5"),
        (["faults", "x"], "faults.x: no list item faults.x"),
        (["name", "y"], "name.y: name is not a table"),
    ],
)
def test_set_path_names_the_key_and_where_it_fails(parts, message):
    base = {"name": "s", "faults": [{"start": 1.0}]}
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        toml.set_path(base, parts, 1, ".".join(parts))


def test_split_key_and_parse_value():
    assert toml.split_key(" a.b.0 ") == ["a", "b", "0"]
    with pytest.raises(ValueError, match="empty component"):
        toml.split_key("a..b")
    assert toml.parse_value("0.5") == 0.5 and toml.parse_value("true") is True
    assert toml.parse_value("[1, 2]") == [1, 2] and toml.parse_value("paper") == "paper"
    assert toml.parse_value('{ kind = "x" }') == {"kind": "x"}


def test_one_line_names_the_field_the_value_and_how_many_more():
    class M(BaseModel):
        a: int
        b: int

    with pytest.raises(ValidationError) as err:
        M.model_validate({"a": "x", "b": "y"})
    line = toml.one_line(err.value, "spec.toml", "sweep")
    assert line.startswith("spec.toml: a: ") and "(got 'x')" in line and "[+1 more]" in line
    assert "\n" not in line


# --------------------------------------------------------------------------- writing


def test_dumps_writes_tables_arrays_of_tables_and_quoted_keys():
    data = {
        "name": 'a "quoted"\nname\twith\x7f and é',
        "n": 3,
        "x": 1e-300,
        "big": 1.5e300,
        "flag": False,
        "empty": [],
        "grid": [[0.0, 1.0], [2.5, -3.0]],
        "mixed": [1, "two", [3.0], {"four": 4}],
        "t": {"a.b": {"grid": [0.1, 0.2]}, "plain key": 1, "": "empty key", "inner": {}},
        "faults": [{"vehicle": 0, "end": None, "sub": {"k": [{"deep": True}]}}, {}],
    }
    text = toml.dumps(data)
    expected = {**data, "faults": [{"vehicle": 0, "sub": {"k": [{"deep": True}]}}, {}]}
    assert tomllib.loads(text) == expected
    assert "[[faults]]" in text and '[t."a.b"]' in text and "end" not in text


def test_dumps_floats_read_back_bit_for_bit_and_ints_stay_ints():
    values = [0.1, 1 / 3, 5e-324, 1.7976931348623157e308, -0.0, 1e16, 123456789012345678]
    back = tomllib.loads(toml.dumps({"v": values}))["v"]
    assert [repr(x) for x in back] == [repr(x) for x in values]
    assert [type(x) for x in back] == [type(x) for x in values]


def test_dumps_writes_unset_fields_as_comments_only_when_asked():
    data = {"a": None, "t": {"b": None, "c": 1}}
    assert tomllib.loads(toml.dumps(data)) == {"t": {"c": 1}}
    shown = toml.dumps(data, unset=True)
    assert "# a: unset" in shown and "# b: unset" in shown
    assert tomllib.loads(shown) == {"t": {"c": 1}}


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"v": [1, None]}, "v.1: TOML has no null"),
        ({"t": {"when": object()}}, "t.when: cannot write object"),
    ],
)
def test_dumps_refuses_what_toml_cannot_hold(data, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        toml.dumps(data)


_SCALARS = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False)
    | st.text()
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.dictionaries(st.text(), _VALUES, max_size=6))
def test_dumps_round_trips_any_json_like_table(data):
    assert tomllib.loads(toml.dumps(data)) == data
