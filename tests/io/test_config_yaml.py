"""The one YAML loader: safe, bounded against alias bombs and deep nesting, one error format."""

from __future__ import annotations

import time

import pytest
from pydantic import BaseModel, Field, ValidationError

from toolkit.errors import InputError
from toolkit.io.config_yaml import (
    MAX_EXPANDED_NODES,
    load_yaml,
    load_yaml_mapping,
    parse_yaml,
    validation_error,
)


def test_parses_plain_yaml_and_shares_small_anchors():
    assert parse_yaml("a: &x [1, 2]\nb: *x\n", "f.yaml") == {"a": [1, 2], "b": [1, 2]}


def test_alias_bomb_is_refused_quickly():
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, 9):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    text = "\n".join(lines) + "\n"
    assert len(text) < 700
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=f"more than {MAX_EXPANDED_NODES}") as exc:
        parse_yaml(text, "features.yaml")
    assert time.perf_counter() - t0 < 1.0
    assert str(exc.value).startswith("features.yaml: line ")


def test_deep_nesting_and_bad_syntax_are_one_line_errors():
    with pytest.raises(InputError, match="nested deeper"):
        parse_yaml("[" * 100 + "]" * 100, "d.yaml")
    with pytest.raises(InputError, match=r"^b\.yaml: line 2: not valid YAML"):
        parse_yaml("a: [1, 2\nb: 3\n", "b.yaml")
    with pytest.raises(InputError, match="python"):
        parse_yaml("a: !!python/object/apply:os.system ['true']\n", "evil.yaml")


def test_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_yaml(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="mapping"):
        load_yaml_mapping(tmp_path / "list.yaml")
    (tmp_path / "empty.yaml").write_text("")
    assert load_yaml_mapping(tmp_path / "empty.yaml") == {}
    with pytest.raises(InputError, match="regular file"):
        load_yaml(tmp_path)


class _M(BaseModel):
    radius_m: float = Field(gt=0, allow_inf_nan=False)
    pose: list[float] = Field(default_factory=list)


def test_validation_errors_name_the_field_or_the_option():
    with pytest.raises(ValidationError) as exc:
        _M(radius_m=float("nan"))
    assert str(validation_error(exc.value, "c.yaml")).startswith("c.yaml: radius_m: ")
    assert str(validation_error(exc.value, "options", {"radius_m": "--radius-m"})).startswith("options: --radius-m: ")
    with pytest.raises(ValidationError) as exc:
        _M(radius_m=1, pose=[1, "x"])
    assert str(validation_error(exc.value, "options", {"pose": "--pose"})).startswith("options: --pose[1]: ")
