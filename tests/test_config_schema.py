"""config.schema.build: every kind of bad value gives a ConfigError naming file, key path, value and
what is allowed; the shipped arm file loads; to_plain inverts build."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import given, settings, strategies as st

from config.files import read_yaml, shipped
from config.schema import ConfigError, build, field_docs, merge, plain_differences, spec, to_plain
from controller.arm import ArmConfig, Geometry

SRC = "arm/test.yaml"


@dataclass(frozen=True)
class Inner:
    gain: float = spec(1.0, gt=0.0, le=10.0, doc="a gain")
    pair: tuple[int, int] = spec((1, 2), ge=0, doc="two counts")


@dataclass(frozen=True)
class Outer:
    enabled: bool = True
    count: int = spec(3, ge=1, lt=100)
    mode: Literal["fast", "slow"] = "fast"
    label: str = "x"
    limit: float | None = spec(None, ge=0.0)
    many: tuple[float, ...] = spec((), le=5.0)
    table: dict[str, float] = spec(default_factory=dict, ge=0.0)
    inner: Inner = field(default_factory=Inner)
    items: tuple[Inner, ...] = ()


def error(cls, data) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        build(cls, data, source=SRC)
    assert str(info.value).startswith(f"{SRC}: ")  # the file name comes first
    return info.value


def test_defaults_and_a_full_build():
    assert build(Outer, None) == Outer()
    obj = build(Outer, {"enabled": False, "count": 7, "mode": "slow", "label": "y", "limit": 2,
                        "many": [1, 2.5], "table": {"a": 1}, "inner": {"gain": 3, "pair": [4, 5]},
                        "items": [{"gain": 0.5}]})
    assert obj.limit == 2.0 and isinstance(obj.limit, float)
    assert obj.many == (1.0, 2.5) and obj.table == {"a": 1.0}
    assert obj.inner == Inner(3.0, (4, 5)) and obj.items == (Inner(0.5),)


def test_unknown_key_names_the_allowed_keys():
    err = error(Outer, {"inner": {"gian": 2.0}})
    assert err.key == "inner.gian" and err.value == 2.0
    assert "unknown key; allowed keys: gain, pair" in str(err)


def test_unknown_non_string_key_is_named():
    err = error(Outer, {5: "x"})
    assert err.key == "5" and "unknown key" in err.allowed


@pytest.mark.parametrize("data,key,allowed", [
    ({"count": True}, "count", "expected a whole number"),        # bool is not a number
    ({"count": 2.0}, "count", "expected a whole number"),
    ({"inner": {"gain": False}}, "inner.gain", "expected a number"),
    ({"inner": {"gain": "1.0"}}, "inner.gain", "expected a number"),
    ({"enabled": 1}, "enabled", "expected true or false"),         # a number is not a bool
    ({"enabled": "yes"}, "enabled", "expected true or false"),
    ({"label": 3}, "label", "expected a string"),
    ({"many": "1, 2"}, "many", "expected a list"),
    ({"many": {"a": 1}}, "many", "expected a list"),
    ({"table": [1]}, "table", "expected a mapping"),
    ({"inner": 3}, "inner", "expected a mapping of Inner settings"),
    ({"limit": "none"}, "limit", "expected a number"),
])
def test_wrong_type(data, key, allowed):
    err = error(Outer, data)
    assert err.key == key and allowed in err.allowed


@pytest.mark.parametrize("data,key,allowed", [
    ({"count": 0}, "count", "out of range: >= 1 and < 100"),
    ({"count": 100}, "count", "out of range: >= 1 and < 100"),
    ({"inner": {"gain": 0.0}}, "inner.gain", "out of range: > 0.0 and <= 10.0"),
    ({"inner": {"gain": 10.5}}, "inner.gain", "out of range"),
    ({"limit": -1}, "limit", "out of range: >= 0.0"),
    ({"many": [1.0, 6.0]}, "many[1]", "out of range: <= 5.0"),
    ({"table": {"b": -2}}, "table.b", "out of range: >= 0.0"),
    ({"items": [{}, {"pair": [0, -1]}]}, "items[1].pair[1]", "out of range: >= 0"),
    ({"inner": {"gain": float("nan")}}, "inner.gain", "expected a finite number"),
    ({"inner": {"gain": float("inf")}}, "inner.gain", "expected a finite number"),
    ({"inner": {"gain": 10 ** 400}}, "inner.gain", "expected a finite number"),
])
def test_out_of_range(data, key, allowed):
    err = error(Outer, data)
    assert err.key == key and allowed in err.allowed


@pytest.mark.parametrize("value", [[1], [1, 2, 3], []])
def test_wrong_tuple_length(value):
    err = error(Outer, {"inner": {"pair": value}})
    assert err.key == "inner.pair" and err.allowed == "expected a list of exactly 2 values"


@pytest.mark.parametrize("value", ["medium", "FAST", 1, True, None])
def test_literal_choices(value):
    err = error(Outer, {"mode": value})
    assert err.key == "mode"
    assert "one of 'fast', 'slow'" in err.allowed or err.allowed == "a value is required"


def test_literal_of_a_number_rejects_a_bool():
    @dataclass(frozen=True)
    class Versioned:
        format: Literal[1] = 1

    assert build(Versioned, {"format": 1}).format == 1
    assert error(Versioned, {"format": True}).allowed == "one of 1"


def test_none_is_accepted_only_where_the_type_allows_it():
    assert build(Outer, {"limit": None}).limit is None
    assert error(Outer, {"count": None}).key == "count"


def test_required_key():
    @dataclass(frozen=True)
    class Needs:
        name: str = spec(doc="required")

    err = error(Needs, {})
    assert err.key == "name" and err.allowed == "required key is missing"


def test_cross_field_check_becomes_a_config_error_at_the_nested_path():
    err = error(ArmConfig, {"limits": {"q_min_rad": [0.0, 0.0, 0.0], "q_max_rad": [-1.0, 1.0, 1.0]}})
    assert err.key == "limits" and "joint 1: need hard_min <= q_min < q_max <= hard_max" in err.allowed


def test_nested_paths_in_the_arm_config():
    err = error(ArmConfig, {"limits": {"v_max_rad_s": [1.0, 1.0, -2.0]}})
    assert err.key == "limits.v_max_rad_s[2]" and err.value == -2.0
    assert str(err) == f"{SRC}: limits.v_max_rad_s[2] = -2.0: out of range: > 0.0"
    assert error(ArmConfig, {"plant_variant": "H3"}).allowed == "one of 'H2', 'H1'"
    assert error(ArmConfig, {"geometry": {"l2_m": True}}).key == "geometry.l2_m"
    assert error(ArmConfig, {"encoders": {"direction": [1, 1, 0]}}).key == "encoders"


def test_long_values_are_shortened_in_the_message():
    err = error(Outer, {"label": ["x" * 200]})
    assert len(str(err)) < 200 and "..." in str(err)


def test_the_shipped_arm_file_equals_the_defaults():
    path = shipped("arm/scorbot-er4pc.yaml")
    arm = build(ArmConfig, read_yaml(path), source=str(path))
    assert arm.geometry == Geometry()
    assert arm.limits.q_min_rad == (-2.60, -0.55, -2.20)
    assert arm.homing == ArmConfig().homing and arm.plant_variant == "H2"


def test_read_yaml_names_the_file(tmp_path: Path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="cannot read the file") as info:
        read_yaml(missing)
    assert info.value.source == str(missing)
    bad_date = tmp_path / "date.yaml"
    bad_date.write_text("when: 2024-13-45\n")
    with pytest.raises(ConfigError, match="invalid YAML value"):
        read_yaml(bad_date)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigError, match="not UTF-8"):
        read_yaml(binary)
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    assert read_yaml(empty) == {}


@settings(max_examples=100, deadline=None)
@given(st.booleans(), st.integers(1, 99), st.sampled_from(["fast", "slow"]), st.text(max_size=10),
       st.one_of(st.none(), st.floats(0.0, 1e6)), st.lists(st.floats(-1e6, 5.0), max_size=4),
       st.floats(1e-6, 10.0), st.tuples(st.integers(0, 10), st.integers(0, 10)))
def test_to_plain_inverts_build(enabled, count, mode, label, limit, many, gain, pair):
    obj = Outer(enabled, count, mode, label, limit, tuple(many), {"k": 1.0}, Inner(gain, pair), (Inner(gain, pair),))
    assert build(Outer, to_plain(obj)) == obj


def test_plain_differences_names_each_changed_leaf_by_its_dotted_key():
    reference = {"gains": {"k_d": [1.2, 1.2, 1.2], "lambda_": [1.0, 1.0, 1.0]}, "n": 8, "draw": "uniform"}
    assert plain_differences(reference, reference) == {}
    ours = {"gains": {"k_d": [1.0, 1.2, 1.2], "lambda_": [1.0, 1.0, 1.0]}, "n": 16, "extra": True}
    # "extra" and "draw" are on one side only: a field added or removed since (an old header)
    assert plain_differences(ours, reference) == {"gains.k_d": [1.0, 1.2, 1.2], "n": 16}
    assert plain_differences({"gains": 3}, {"gains": {"k_d": 1}}) == {"gains": 3}   # a mapping replaced whole
    assert plain_differences(2, 2.0) == {}     # what JSON reads back equals what was written


def test_merge_is_deep_and_override_wins():
    base = {"a": 1, "n": {"x": 1, "y": 2}}
    assert merge(base, {"n": {"y": 3}, "b": 2}) == {"a": 1, "n": {"x": 1, "y": 3}, "b": 2}
    assert base == {"a": 1, "n": {"x": 1, "y": 2}}


def test_field_docs():
    assert field_docs(Inner) == {"gain": "a gain", "pair": "two counts"}
