"""Typed configuration dataclasses that round-trip through JSON with every artefact.

Every field is checked against its annotation whenever a config is built (directly, by ``replace``, by
``from_dict`` or ``load``), so a value of the wrong type fails at once, naming ``Class.field``, instead of deep
inside torch or MuJoCo later. The rules, by annotation:

- ``int``: a Python or NumPy integer, stored as ``int``. Bools and floats are refused, ``10.0`` too: JSON keeps
  integers as integers, so no saved config needs it, and a float where a count belongs is usually a mistake.
- ``float``: any real number but a bool, stored as ``float``; NaN and infinities are refused.
- ``bool``: a Python or NumPy bool (``0`` and ``1`` are refused).
- ``str``: a string; a path (``os.PathLike``) is stored as its string.
- ``Literal[...]``: one of the listed values.
- ``X | None``: None or an ``X``.
- ``tuple[X, ...]``: a tuple, list (JSON's form) or 1-D array of ``X``, stored as a tuple.
- ``dict[K, V]``: a dict with ``K`` keys and ``V`` values.
- a config class: an instance, or a dict of its fields (the form saved JSON holds).
- ``Any``: anything.

Subclasses put their own checks (ranges, rules between fields) in ``_validate``, which runs after the type
checks and so sees the stored types.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

import numpy as np

T = TypeVar("T", bound="JsonConfig")

_SINGULAR = {int: "an integer", float: "a finite number", bool: "a bool", str: "a string"}
_PLURAL = {int: "integers", float: "finite numbers", bool: "bools", str: "strings"}


@dataclasses.dataclass(frozen=True)
class JsonConfig:
    """Base for configs: ``to_dict``/``from_dict``/``save``/``load``, unknown keys rejected by name, every field
    checked against its annotation at construction (see the module's docstring), then ``_validate``."""

    def __post_init__(self) -> None:
        cls = type(self)
        for name, hint in _field_hints(cls).items():
            value = getattr(self, name)
            try:
                checked = _check(value, hint, f"{cls.__name__}.{name}")
            except _Mismatch as mismatch:
                raise ValueError(str(mismatch)) from None
            if checked is not value:
                object.__setattr__(self, name, checked)  # frozen: the stored form (float, tuple, ...)
        self._validate()

    def _validate(self) -> None:
        """Checks beyond the fields' types (ranges, rules between fields); raise ``ValueError`` naming the field.

        Runs after the type checks, on the stored values. Subclasses override it; the base checks nothing more.
        """

    def _require_positive_seconds(self, *names: str) -> None:
        """For ``_validate``: each named field is a positive number of seconds (or None, where it may be)."""
        hints = _field_hints(type(self))
        for name in names:
            value = getattr(self, name)
            if value is None or value > 0:
                continue
            optional = type(None) in typing.get_args(hints[name])
            raise ValueError(
                f"{type(self).__name__}.{name} must be a positive number of seconds{' or None' if optional else ''}, "
                f"got {value!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any]) -> T:
        if not isinstance(data, dict):
            raise ValueError(f"{cls.__name__} needs a dict of its fields, got {_short_repr(data)} ({_kind(data)})")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {unknown}; fields are {sorted(names)}")
        return cls(**data)

    def replace(self: T, **changes: Any) -> T:
        """A copy with ``changes``; unknown field names raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(f"{type(self).__name__} has no field(s) {unknown}; fields are {sorted(names)}")
        return dataclasses.replace(self, **changes)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def save(self, path: str | Path) -> None:
        from mbrl_gym.common.io import atomic_write_text

        atomic_write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls: type[T], path: str | Path) -> T:
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is not valid JSON: {error}") from None
        return cls.from_dict(data)


class _Mismatch(Exception):
    """A value that does not fit its annotation: where it sits, what was expected, what it was."""

    def __init__(self, where: str, expected: str, value: Any, show_type: bool = True):
        super().__init__(where, expected, value, show_type)
        self.where, self.expected, self.value, self.show_type = where, expected, value, show_type

    def __str__(self) -> str:
        got = _short_repr(self.value) + (f" ({_kind(self.value)})" if self.show_type else "")
        return f"{self.where} must be {self.expected}, got {got}"


_HINTS: dict[type, dict[str, Any]] = {}


def _field_hints(cls: type) -> dict[str, Any]:
    """The resolved annotation of each init field (the modules use ``from __future__ import annotations``)."""
    if cls not in _HINTS:  # resolved once per class: get_type_hints evaluates every annotation string
        hints = typing.get_type_hints(cls)
        _HINTS[cls] = {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}
    return _HINTS[cls]


def _check(value: Any, hint: Any, where: str) -> Any:
    """``value`` in its stored form for annotation ``hint``; ``_Mismatch`` where it does not fit."""
    if hint is Any:
        return value
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        return _check_union(value, args, where)
    if origin is Literal:
        # A value equal to an option but of another type (True for 1, 1.0 for 1) is not that option.
        if any(type(value) is type(option) and value == option for option in args):
            return value
        raise _Mismatch(where, f"one of {', '.join(map(repr, args))}", value)
    if origin is tuple:
        return _check_tuple(value, hint, where)
    if origin is dict:
        return _check_dict(value, hint, where)
    if hint is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise _Mismatch(where, _SINGULAR[bool], value)
    if hint is int:
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        raise _Mismatch(where, _SINGULAR[int], value)
    if hint is float:
        if not isinstance(value, numbers.Real) or isinstance(value, (bool, np.bool_)):
            raise _Mismatch(where, _SINGULAR[float], value)
        try:
            number = float(value)
        except OverflowError:  # an int too large for a float
            number = math.inf
        if not math.isfinite(number):
            raise _Mismatch(where, _SINGULAR[float], number, show_type=False)
        return number
    if hint is str:
        if isinstance(value, os.PathLike):
            value = os.fspath(value)
        if isinstance(value, str):
            return value
        raise _Mismatch(where, _SINGULAR[str], value)
    if isinstance(hint, type) and issubclass(hint, JsonConfig):
        if isinstance(value, hint):
            return value
        if isinstance(value, dict):
            try:
                return hint.from_dict(value)
            except ValueError as error:  # it names the inner field; say where the dict sat
                raise ValueError(f"{where}: {error}") from None
        raise _Mismatch(where, f"a {hint.__name__} (or a dict of its fields)", value)
    if isinstance(hint, type) and origin is None:
        if isinstance(value, hint):
            return value
        raise _Mismatch(where, f"a {hint.__name__}", value)
    # A programming error, not a user's: a field was given an annotation these rules do not cover.
    raise TypeError(f"{where}: JsonConfig cannot check the annotation {hint!r}; add a rule for it in common/config.py")


def _check_union(value: Any, args: tuple[Any, ...], where: str) -> Any:
    options = [a for a in args if a is not type(None)]
    if value is None and len(options) < len(args):
        return None
    mismatches = []
    for option in options:
        try:
            return _check(value, option, where)
        except _Mismatch as mismatch:
            mismatches.append(mismatch)
    inner = [m for m in mismatches if m.where != where]
    if len(options) == 1 and inner:
        raise inner[0]  # an element of the one option was wrong: say which
    expected = " or ".join(_describe(o) for o in options) + (" or None" if len(options) < len(args) else "")
    shown = mismatches[0].value if len(mismatches) == 1 else value  # nan rather than np.float64(nan)
    raise _Mismatch(where, expected, shown, show_type=all(m.show_type for m in mismatches))


def _check_tuple(value: Any, hint: Any, where: str) -> tuple[Any, ...]:
    args = typing.get_args(hint)
    if not (isinstance(value, (tuple, list)) or (isinstance(value, np.ndarray) and value.ndim == 1)):
        raise _Mismatch(where, _describe(hint), value)
    if len(args) == 2 and args[1] is Ellipsis:
        hints = [args[0]] * len(value)
    else:
        hints = list(args)
        if len(value) != len(hints):
            raise _Mismatch(where, _describe(hint), value)
    return tuple(_check(item, hint, f"{where}[{i}]") for i, (item, hint) in enumerate(zip(value, hints, strict=True)))


def _check_dict(value: Any, hint: Any, where: str) -> dict[Any, Any]:
    key_hint, value_hint = typing.get_args(hint) or (Any, Any)
    if not isinstance(value, dict):
        raise _Mismatch(where, _describe(hint), value)
    # A new dict: the config keeps its own, whatever the caller does with theirs later.
    return {_check(k, key_hint, f"{where} key"): _check(v, value_hint, f"{where}[{k!r}]") for k, v in value.items()}


def _describe(hint: Any, plural: bool = False) -> str:
    """What ``hint`` accepts, in words: "an integer", "a list or tuple of strings", ..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in _SINGULAR:
        return (_PLURAL if plural else _SINGULAR)[hint]
    if hint is Any:
        return "values" if plural else "any value"
    if origin in (Union, types.UnionType):
        return " or ".join("None" if a is type(None) else _describe(a, plural) for a in args)
    if origin is Literal:
        return f"{'values' if plural else 'one'} of {', '.join(map(repr, args))}"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"{'lists or tuples' if plural else 'a list or tuple'} of {_describe(args[0], plural=True)}"
        return f"{'lists or tuples' if plural else 'a list or tuple'} of {len(args)} values"
    if origin is dict:
        key, item = args if args else (Any, Any)
        keys = "" if key is Any else f" with {_describe(key, plural=True)} as keys"
        items = "" if item is Any else f" and {_describe(item, plural=True)} as values"
        return f"{'dicts' if plural else 'a dict'}{keys}{items}"
    name = getattr(hint, "__name__", repr(hint))
    return f"{name}s" if plural else f"a {name}"


def _kind(value: Any) -> str:
    return type(value).__name__


def _short_repr(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
