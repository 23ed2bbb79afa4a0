"""Typed reading of YAML configuration with one clear error per bad field.

Every loader in the project reads its file through a `Fields` view, so that a bad file always fails
with the same shape of message: `<file>: field '<dotted.path>': expected <what>, got <value>`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

_MISSING = object()


class ConfigError(ValueError):
    """A configuration file that cannot be used. The message names the file, the field and what was
    expected."""

    def __init__(self, source: str, field: str, expected: str, got: object = _MISSING) -> None:
        self.source = source
        self.field = field
        self.expected = expected
        where = f"{source}: field '{field}'" if field else source
        message = f"{where}: {expected}" if got is _MISSING else f"{where}: expected {expected}, got {got!r}"
        super().__init__(message)


def load_yaml_file(path: Path) -> Fields:
    """Parse a YAML file into a `Fields` view of its top-level mapping."""
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "", f"cannot be read ({exc.strerror})") from exc
    return parse_yaml_text(text, source)


def parse_yaml_text(text: str, source: str) -> Fields:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(source, "", f"is not valid YAML{at}: {getattr(exc, 'problem', exc)}") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(source, "", "a mapping at the top level", data)
    return Fields(data, source, "")


class Fields:
    """A read-only view of one mapping in a configuration file that knows where it came from."""

    def __init__(self, data: Mapping[str, Any], source: str, path: str) -> None:
        self._data = data
        self.source = source
        self.path = path

    def _field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, expected: str, got: object = _MISSING) -> ConfigError:
        return ConfigError(self.source, self._field(key), expected, got)

    def has(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> list[str]:
        return [str(k) for k in self._data]

    def reject_unknown(self, allowed: set[str]) -> None:
        """Unknown keys are usually typos: fail on them instead of silently using a default."""
        for key in self._data:
            if key not in allowed:
                raise ConfigError(
                    self.source, self._field(str(key)), f"one of the known fields {sorted(allowed)}", "unknown"
                )

    def _get(self, key: str, default: object) -> object:
        if key in self._data:
            return self._data[key]
        if default is _MISSING:
            raise ConfigError(self.source, self._field(key), "a value (the field is required)")
        return default

    def number(
        self,
        key: str,
        default: float | object = _MISSING,
        *,
        min_value: float | None = None,
        max_value: float | None = None,
        exclusive_min: bool = False,
    ) -> float:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.error(key, "a finite number", value)
        v = float(value)
        if min_value is not None and (v <= min_value if exclusive_min else v < min_value):
            op = ">" if exclusive_min else ">="
            raise self.error(key, f"a number {op} {min_value}", value)
        if max_value is not None and v > max_value:
            raise self.error(key, f"a number <= {max_value}", value)
        return v

    def positive(self, key: str, default: float | object = _MISSING) -> float:
        return self.number(key, default, min_value=0.0, exclusive_min=True)

    def integer(
        self, key: str, default: int | object = _MISSING, *, min_value: int | None = None,
        max_value: int | None = None,
    ) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, "an integer", value)
        if min_value is not None and value < min_value:
            raise self.error(key, f"an integer >= {min_value}", value)
        if max_value is not None and value > max_value:
            raise self.error(key, f"an integer <= {max_value}", value)
        return value

    def string(self, key: str, default: str | object = _MISSING, *, choices: tuple[str, ...] = ()) -> str:
        value = self._get(key, default)
        if not isinstance(value, str) or not value:
            raise self.error(key, "a non-empty string", value)
        if choices and value not in choices:
            raise self.error(key, f"one of {list(choices)}", value)
        return value

    def boolean(self, key: str, default: bool | object = _MISSING) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, "true or false", value)
        return value

    def mapping(self, key: str, default: Mapping[str, Any] | object = _MISSING) -> Fields:
        value = self._get(key, default)
        if not isinstance(value, Mapping):
            raise self.error(key, "a mapping", value)
        return Fields(value, self.source, self._field(key))

    def mappings(self, key: str, *, min_items: int = 0, default: list[Any] | object = _MISSING) -> Iterator[Fields]:
        """A list of mappings; each item's errors name its index (`tasks[3].from`)."""
        value = self._get(key, default)
        if not isinstance(value, list):
            raise self.error(key, "a list", value)
        if len(value) < min_items:
            raise self.error(key, f"a list of at least {min_items} item(s)", f"{len(value)} item(s)")
        for i, item in enumerate(value):
            if not isinstance(item, Mapping):
                raise ConfigError(self.source, f"{self._field(key)}[{i}]", "a mapping", item)
            yield Fields(item, self.source, f"{self._field(key)}[{i}]")

    def point(self, key: str, default: tuple[float, float] | object = _MISSING) -> tuple[float, float]:
        """An [x, y] pair in metres."""
        value = self._get(key, default)
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise self.error(key, "a pair [x, y] of numbers", value)
        return (float(value[0]), float(value[1]))
