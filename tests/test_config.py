"""The one settings reader and writer (rlcr.core.config): round trips, error wording, attribute docstrings."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace

import pytest
import tomli_w

from rlcr.core.config import NONE, ConfigError, config_from_table, config_to_table, field_docs, typed_value
from rlcr.core.errors import RlcrError
from rlcr.rl.config import DQNConfig
from rlcr.run import RunConfig


def settings_classes(*roots: type) -> list[type]:
    """Every settings dataclass reachable from `roots` through fields (the roots included), in order."""
    found: list[type] = []
    todo = list(roots)
    while todo:
        cls = todo.pop(0)
        if cls in found:
            continue
        found.append(cls)
        todo += [t for t in typing.get_type_hints(cls).values() if is_dataclass(t)]
    return found


SETTINGS = settings_classes(RunConfig, DQNConfig)


def through_toml(table: dict) -> dict:
    """The table as a TOML file holds it: written and parsed again."""
    return tomllib.loads(tomli_w.dumps(table))


def changed(config):
    """`config` with as many settings changed as its classes accept, nested dataclasses included: every int
    up by one, every float scaled, every bool flipped, optional settings None where they have a value and a
    value where they are None, tuples with their first entry changed."""
    kinds = typing.get_type_hints(type(config))
    for f in fields(config):
        value = getattr(config, f.name)
        if is_dataclass(value):
            candidates = [changed(value)]
        else:
            candidates = _candidates(value, kinds[f.name])
        for candidate in candidates:
            try:
                config = replace(config, **{f.name: candidate})
            except (ValueError, TypeError):
                continue
            break
    return config


def _candidates(value, kind) -> list:
    if value is None:
        return [0.5, 1.0, 2.0, 5.0, 100.0]
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        return [None, *_candidates(value, next(t for t in typing.get_args(kind) if t is not type(None)))]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value - 1]
    if isinstance(value, float):
        return [value * 1.5 if value else 0.1, value * 0.75, value + 0.5]
    if isinstance(value, tuple) and value:
        first = value[0]
        if isinstance(first, float):
            return [(first * 0.5 if first else 0.1, *value[1:]), (first + 0.5, *value[1:])]
        if isinstance(first, str):
            return [value[1:]] if len(value) > 1 else []
    return []


def differences(a, b, prefix: str = "") -> list[str]:
    """The settings (dotted names) in which two configs of the same class differ."""
    out = []
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if is_dataclass(x):
            out += differences(x, y, f"{prefix}{f.name}.")
        elif x != y:
            out.append(prefix + f.name)
    return out


# ---------------------------------------------------------------- round trips


def test_the_default_run_config_round_trips_through_toml():
    table = through_toml(config_to_table(RunConfig()))
    assert config_from_table(RunConfig(), table, "config.toml") == RunConfig()
    assert table["search"]["body_gap"] == RunConfig().search.body_gap != NONE  # a run's default, written out


def test_a_run_config_with_every_section_changed_round_trips_through_toml():
    config = replace(changed(RunConfig()), scenario="paper-2v", model="models/x.pt")
    diff = differences(RunConfig(), config)
    sections = [f.name for f in fields(RunConfig) if is_dataclass(getattr(RunConfig(), f.name))]
    assert all(any(d.startswith(s + ".") for d in diff) for s in sections), diff
    assert any(getattr(RunConfig(), f.name) != getattr(config, f.name) for f in fields(RunConfig)
               if not is_dataclass(getattr(config, f.name)))
    assert len(diff) > 50, diff
    table = through_toml(config_to_table(config))
    assert config_from_table(RunConfig(), table, "config.toml") == config
    # read over another base: every setting is in the table, so the base does not matter
    assert config_from_table(replace(RunConfig(), plant="kinematic"), table, "config.toml") == config


def test_optional_settings_are_written_none_and_read_back():
    config = replace(RunConfig(), search=replace(RunConfig().search, body_gap=None))
    table = through_toml(config_to_table(config))
    assert table["search"]["body_gap"] == NONE == "none"
    assert config_from_table(RunConfig(), table, "c.toml").search.body_gap is None
    assert config_from_table(RunConfig(), {}, "c.toml").search.body_gap == RunConfig().search.body_gap


def test_the_dqn_config_round_trips_and_reads_through_from_dict():
    config = changed(DQNConfig())
    assert differences(DQNConfig(), config)
    assert DQNConfig.from_dict(through_toml(config.to_dict())) == config
    assert config_from_table(DQNConfig(), through_toml(config_to_table(config)), "c.toml") == config


def test_partial_tables_keep_the_base_values():
    base = replace(RunConfig(), plant="kinematic")
    config = config_from_table(base, {"scenario": "paper-2v", "mpc": {"horizon": 20}}, "my.toml")
    assert config.plant == "kinematic" and config.scenario == "paper-2v" and config.mpc.horizon == 20
    assert config.search == base.search and config.mpc == replace(base.mpc, horizon=20)


# ---------------------------------------------------------------- error wording


@dataclass(frozen=True)
class Deeper:
    x: float = 1.0
    """A number."""
    n: int = 2
    """A whole number."""

    def __post_init__(self) -> None:
        if self.n < 0:
            raise ConfigError(f"n must be >= 0, got {self.n}")


@dataclass(frozen=True)
class Inner:
    deeper: Deeper = field(default_factory=Deeper)
    """A table in a table."""
    pair: tuple[float, float] = (0.0, 1.0)
    """Two numbers."""
    maybe: int | None = None
    """A whole number or none."""


@dataclass(frozen=True)
class Outer:
    flag: bool = False
    """Yes or no."""
    inner: Inner = field(default_factory=Inner)
    """A table."""


@pytest.mark.parametrize("table, message", [
    ({"mpc": {"horizont": 3}}, "suite.toml: unknown key 'horizont' in [mpc] (known: "),
    ({"bogus": 1, "bogus2": 2}, "suite.toml: unknown keys 'bogus', 'bogus2' (known: scenario, "),
    ({"search": {"max_steps": "x"}}, "suite.toml: [search] max_steps must be a whole number, got 'x'"),
    ({"search": {"max_steps": 3.0}}, "suite.toml: [search] max_steps must be a whole number, got 3.0"),
    ({"search": {"max_steps": True}}, "suite.toml: [search] max_steps must be a whole number, got True"),
    ({"search": {"max_steps": 2**64}}, ("suite.toml: [search] max_steps = 18446744073709551616 is beyond a "
                                        "64-bit whole number")),
    ({"search": {"max_steps": 0}}, "suite.toml: [search]: "),
    ({"search": {"body_gap": "nothing"}}, ("suite.toml: [search] body_gap must be a number or 'none', got "
                                           "'nothing'")),
    ({"faults": {"drop_probability": math.nan}}, ("suite.toml: [faults] drop_probability must be a finite "
                                                  "number, got nan")),
    ({"faults": {"drop_probability": -math.inf}}, "drop_probability must be a finite number, got -inf"),
    ({"faults": {"drop_probability": 10**30}}, "drop_probability must be a finite number, got "),
    ({"faults": {"actuation_noise": [0.1]}},
     "suite.toml: [faults] actuation_noise must have 2 entries, got 1"),
    ({"faults": {"actuation_noise": [0.1, "x"]}},
     "suite.toml: [faults] actuation_noise[1] must be a number, got 'x'"),
    ({"faults": {"silent_vehicle": 3}}, "suite.toml: [faults] silent_vehicle must be a string, got 3"),
    ({"audit": 3}, "suite.toml: [audit] must be a table, got 3"),
    ({"plant": "lego"}, "suite.toml: unknown plant 'lego'"),
])
def test_errors_name_the_file_the_table_and_the_key(table, message):
    with pytest.raises(ConfigError) as info:
        config_from_table(RunConfig(), table, "suite.toml")
    assert message in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, RlcrError)


@pytest.mark.parametrize("table, message", [
    ({"inner": {"deeper": {"x": "a"}}}, "f.toml: [inner.deeper] x must be a number, got 'a'"),
    ({"inner": {"deeper": {"y": 1}}}, "f.toml: unknown key 'y' in [inner.deeper] (known: x, n)"),
    ({"inner": {"deeper": {"n": -1}}}, "f.toml: [inner.deeper]: n must be >= 0, got -1"),
    ({"inner": {"deeper": []}}, "f.toml: [inner.deeper] must be a table, got []"),
    ({"inner": {"pair": 1.0}}, "f.toml: [inner] pair must be an array, got 1.0"),
    ({"inner": {"maybe": 1.5}}, "f.toml: [inner] maybe must be a whole number or 'none', got 1.5"),
    ({"flag": "yes"}, "f.toml: flag must be true or false, got 'yes'"),
])
def test_nested_tables_are_named_by_their_path(table, message):
    with pytest.raises(ConfigError) as info:
        config_from_table(Outer(), table, "f.toml")
    assert str(info.value).startswith(message), str(info.value)


def test_a_where_with_a_table_names_sub_tables_below_it():
    with pytest.raises(ConfigError, match=r"^s\.toml: \[outer\.inner\.deeper\] x must be a number"):
        config_from_table(Outer(), {"inner": {"deeper": {"x": "a"}}}, "s.toml: [outer]")
    read = config_from_table(Outer(), {"inner": {"deeper": {"n": 5}, "maybe": "none", "pair": [1, 2]}}, "f")
    assert read == Outer(inner=Inner(Deeper(n=5), pair=(1.0, 2.0), maybe=None))
    assert isinstance(read.inner.pair[0], float)


def test_the_writer_refuses_what_no_file_can_hold():
    with pytest.raises(ConfigError, match=r"inner\.deeper\.x = inf cannot be written"):
        config_to_table(Outer(inner=Inner(Deeper(x=math.inf))))
    assert config_to_table(Outer()) == {"flag": False, "inner": {"deeper": {"x": 1.0, "n": 2},
                                                                 "pair": [0.0, 1.0], "maybe": "none"}}


def test_typed_value_is_the_check_of_one_value():
    assert typed_value(3, float, "x") == 3.0 and isinstance(typed_value(3, float, "x"), float)
    assert typed_value([1, 2], tuple[int, ...], "x") == (1, 2)
    with pytest.raises(ConfigError, match=r"^a\.toml: k must be true or false, got 1$"):
        typed_value(1, bool, "a.toml: k")


# ---------------------------------------------------------------- attribute docstrings


@pytest.mark.parametrize("cls", SETTINGS, ids=[c.__name__ for c in SETTINGS])
def test_every_setting_has_an_attribute_docstring(cls):
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not missing, f"{cls.__module__}.{cls.__name__}: no attribute docstring for {', '.join(missing)}"


def test_field_docs_reads_attribute_docstrings_and_inherited_fields():
    assert field_docs(Deeper) == {"x": "A number.", "n": "A whole number."}

    @dataclass(frozen=True)
    class More(Deeper):
        z: str = ""
        """Text,
        on two lines."""

    assert field_docs(More) == {"x": "A number.", "n": "A whole number.", "z": "Text, on two lines."}
    from rlcr.rl.config import field_help

    assert field_help("gamma") == field_docs(DQNConfig)["gamma"] == "Discount factor."
