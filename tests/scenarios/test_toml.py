"""scenarios.toml: reading built-ins and files, dotted keys, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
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
