"""One way to configure rlcr: settings are frozen dataclasses with attribute docstrings, read from TOML tables
and written back by the functions here, and `ConfigError` is the error every setting that cannot be used
raises, worded for the user (the file and the key where there is one).

    config = config_from_table(RunConfig(), {"plant": "kinematic", "mpc": {"horizon": 20}}, "my.toml")
    config_to_table(config)      # the TOML-ready table; config_from_table(RunConfig(), it, ...) == config
    field_docs(MpcConfig)        # {"horizon": "...", ...}: the attribute docstrings

The table's form of a setting, by the field's annotation:

- `bool`, `str`: a TOML boolean, string;
- `int`: a TOML integer (a float such as 3.0 is refused), at most 64 bits;
- `float`: a TOML integer or float, finite (NaN and infinities are refused, so no setting is ever non-finite
  in a file; `config_to_table` refuses to write one);
- `tuple[T, ...]`, `tuple[T1, T2]`: an array of the entries' forms (of that length);
- `T | None`: the form of T, or the string "none" (`NONE`) for None: TOML has no null, and leaving the key
  out means "the default", which for some settings is not None;
- a dataclass: a sub-table of its fields (`[mpc.solver]`), read recursively; keys left out keep `base`'s.

Unknown keys, values of the wrong type, NaN, infinities and integers beyond 64 bits are `ConfigError`s naming
the file and the key: `suite.toml: [mpc] horizon must be a whole number, got 'x'`. A value the dataclass's own
`__post_init__` refuses is one too, prefixed with the file and table.
"""

from __future__ import annotations

import ast
import inspect
import itertools
import math
import textwrap
import types
import typing
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from rlcr.core.errors import RlcrError
from rlcr.core.userfiles import InputFileError, read_user_toml

NONE = "none"
"""How a setting that is None is written in a TOML table (which has no null)."""
MAX_INT = 2**63 - 1
"""Largest whole number a setting may have: a 64-bit integer, what numpy, torch and IPOPT can hold (a larger
one, which TOML allows, is a typing error)."""


class ConfigError(ValueError, RlcrError):
    """A setting that cannot be used: an unknown key, a wrong type, a value out of range."""


def show(value: Any, limit: int = 40) -> str:
    """repr(value) cut to `limit` characters, for messages about values of any size (huge ints, long text)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**limit:
        return f"an integer of {len(str(abs(value)))} digits"  # str() first: repr of a huge int is slow
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def listed(items: list[str], limit: int = 10) -> str:
    """The first `limit` items, comma-separated, and how many more there are."""
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


# ---------------------------------------------------------------- reading


def config_from_table(base: Any, table: Any, where: str) -> Any:
    """The dataclass instance `base` with the table's values in place of its own, after checking that every
    key is a field and every value has the field's type (see the module docstring). `base` carries the
    defaults: a run's, which may differ from the section class's own (RunConfig's search keeps bodies apart,
    say).

    `where` names the table in errors: a file (`config.toml`), or a file and a table (`suite.toml: [mpc]`);
    sub-tables are named `[mpc.solver]`."""
    source, path = _split(where)
    return _read(base, table, source, path)


def _read(base: Any, table: Any, source: str, path: tuple[str, ...]) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{_place(source, path)} must be a table, got {show(table)}")
    cls = type(base)
    kinds = field_types(cls)
    check_keys(table, list(kinds), _place(source, path))
    values = {}
    for key, value in table.items():
        kind = kinds[key]
        if is_dataclass(kind):
            values[key] = _read(getattr(base, key), value, source, (*path, key))
        else:
            values[key] = typed_value(value, kind, _name(source, path, key))
    try:
        return replace(base, **values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{_place(source, path)}: {exc}") from None


def check_keys(table: dict, known: list[str] | tuple[str, ...], where: str) -> None:
    """ConfigError naming `where` (a file, or a file and a table as in `config_from_table`) when the table has
    keys that are not `known`."""
    extra = sorted(set(table) - set(known), key=str)
    if extra:
        source, path = _split(where)
        inside = f" in [{'.'.join(path)}]" if path else ""
        keys = f"key{'s' if len(extra) > 1 else ''} {listed([show(k) for k in extra])}"
        raise ConfigError(f"{source}: unknown {keys}{inside} (known: {', '.join(known)})")


def typed_value(value: Any, kind: Any, name: str) -> Any:
    """`value`, a TOML value, as the setting of type `kind` it stands for (tuples for arrays, floats for
    numbers, None for "none"); ConfigError naming `name` when it has another type or is not finite."""
    origin = typing.get_origin(kind)
    if origin is tuple:
        items = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{name} must be an array, got {show(value)}")
        if len(items) == 2 and items[1] is Ellipsis:
            return tuple(typed_value(v, items[0], f"{name}[{k}]") for k, v in enumerate(value))
        if len(value) != len(items):
            raise ConfigError(f"{name} must have {len(items)} entries, got {len(value)}")
        return tuple(typed_value(v, t, f"{name}[{k}]") for k, (v, t) in enumerate(zip(value, items)))
    if origin in (typing.Union, types.UnionType):
        inner = _optional(kind, name)
        if value == NONE:
            return None
        if not _has_form(value, inner):
            raise ConfigError(f"{name} must be {_KIND_NAMES[inner]} or {NONE!r}, got {show(value)}")
        return typed_value(value, inner, name)
    if kind is float:
        problem = number_problem(value)
        if problem:
            raise ConfigError(f"{name} {problem}")
        return float(value)
    if kind in _KIND_NAMES:
        if not _has_form(value, kind):
            raise ConfigError(f"{name} must be {_KIND_NAMES[kind]}, got {show(value)}")
        if kind is int and abs(value) > MAX_INT:
            raise ConfigError(f"{name} = {show(value)} is beyond a 64-bit whole number")
        return value
    raise ConfigError(f"{name}: a setting of type {kind} cannot be set in a file")


def number_problem(value: Any) -> str | None:
    """Why a TOML value is not a finite number (the words after its name), or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"must be a number, got {show(value)}"
    if not math.isfinite(value) if isinstance(value, float) else abs(value) > MAX_INT:
        return f"must be a finite number, got {show(value)}"
    return None


_KIND_NAMES = {bool: "true or false", int: "a whole number", float: "a number", str: "a string",
               list: "an array"}


def _has_form(value: Any, kind: Any) -> bool:
    """Whether `value` has the TOML type a setting of type `kind` is written as (not whether it is finite)."""
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if typing.get_origin(kind) is tuple:
        return isinstance(value, list | tuple)
    return isinstance(value, kind)


def _optional(kind: Any, name: str) -> Any:
    """T of an annotation `T | None`; ConfigError for other unions, and for `str | None` ("none" would be
    ambiguous)."""
    options = [t for t in typing.get_args(kind) if t is not type(None)]
    if len(options) != 1 or len(typing.get_args(kind)) != 2 or options[0] is str or is_dataclass(options[0]):
        raise ConfigError(f"{name}: a setting of type {kind} cannot be set in a file")
    return options[0]


def _split(where: str) -> tuple[str, tuple[str, ...]]:
    """(`source`, table path) of a `where` such as `suite.toml: [mpc.solver]`."""
    if where.endswith("]"):
        source, sep, table = where.rpartition(": [")
        if sep:
            return source, tuple(table[:-1].split("."))
    return where, ()


def _place(source: str, path: tuple[str, ...]) -> str:
    return f"{source}: [{'.'.join(path)}]" if path else source


def _name(source: str, path: tuple[str, ...], key: str) -> str:
    return f"{_place(source, path)} {key}" if path else f"{source}: {key}"


def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of every field of dataclass `cls`, in field order."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls)}


def read_config_file(path: str | Path, what: str = "config") -> dict[str, Any]:
    """The parsed TOML of a user's settings file, read within `rlcr.core.userfiles`' limits; ConfigError
    naming the file when it cannot be read or parsed."""
    try:
        return read_user_toml(path, what)
    except InputFileError as exc:
        raise ConfigError(str(exc)) from None


# ---------------------------------------------------------------- writing


def config_to_table(config: Any) -> dict[str, Any]:
    """The TOML-ready table of a settings dataclass (sub-tables for nested ones, arrays for tuples, "none" for
    None): `config_from_table(default, config_to_table(c), ...) == c` for any default of the same class.
    ConfigError for a value no table can hold (a non-finite number)."""
    kinds = field_types(type(config))
    return {f.name: _plain(getattr(config, f.name), kinds[f.name], f.name) for f in fields(config)}


def _plain(value: Any, kind: Any, name: str) -> Any:
    if is_dataclass(value):
        try:
            return config_to_table(value)
        except ConfigError as exc:
            raise ConfigError(f"{name}.{exc}") from None
    if value is None:
        _optional(kind, name)
        return NONE
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        kind = _optional(kind, name)
    if isinstance(value, list | tuple):
        items = typing.get_args(kind)
        item_kinds = [items[0]] * len(value) if len(items) == 2 and items[1] is Ellipsis else items
        return [_plain(v, k, f"{name}[{i}]") for i, (v, k) in enumerate(zip(value, item_kinds))]
    if hasattr(value, "item") and not isinstance(value, bool | int | float | str):  # a numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{name} = {value} cannot be written: settings files hold finite numbers only")
    return value


# ---------------------------------------------------------------- documentation


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstring (a string right after the field) of every field of dataclass `cls` that has
    one, whitespace collapsed; inherited fields are read from the class that declares them."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not is_dataclass(klass) or klass is object:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # defined where no source is kept
            continue
        body = ast.parse(source).body[0].body
        for node, nxt in itertools.pairwise(body):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    names = [f.name for f in fields(cls)]
    return {name: docs[name] for name in names if name in docs}
