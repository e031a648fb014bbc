"""Typed, path-aware access to a parsed YAML mapping, raising CellDescriptionError on misuse.

Every read names its key path, so an error says exactly which value in which file is wrong.
Unknown keys are refused (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from cell_core.errors import CellDescriptionError


class MappingReader:
    """Reads the keys of one YAML mapping; ``finish()`` refuses keys nobody read."""

    def __init__(self, file_path: str, key_path: str, data: object):
        if not isinstance(data, Mapping):
            raise CellDescriptionError(file_path, key_path or "<root>", data, "a mapping")
        self.file_path = file_path
        self.key_path = key_path
        self._data = data
        self._read: set[str] = set()

    def _path(self, key: str) -> str:
        return f"{self.key_path}.{key}" if self.key_path else key

    def error(self, key: str, value: object, allowed: str) -> CellDescriptionError:
        return CellDescriptionError(self.file_path, self._path(key), value, allowed)

    def keys(self) -> list[str]:
        return [str(k) for k in self._data]

    def raw(self, key: str, default: object = ...) -> object:
        self._read.add(key)
        if key not in self._data:
            if default is ...:
                raise self.error(key, "<missing>", "a value (this key is required)")
            return default
        return self._data[key]

    def mapping(self, key: str) -> MappingReader:
        return MappingReader(self.file_path, self._path(key), self.raw(key))

    def string(self, key: str, choices: Sequence[str] | None = None, default=...) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value:
            raise self.error(key, value, "a non-empty string")
        if choices is not None and value not in choices:
            raise self.error(key, value, "one of " + ", ".join(choices))
        return value

    def boolean(self, key: str, default=...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "true or false")
        return value

    def integer(self, key: str, low: int, high: int, default=...) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.error(key, value, f"an integer in [{low}, {high}]")
        return value

    def number(self, key: str, low: float, high: float, default=...) -> float:
        value = self.raw(key, default)
        return self._check_number(key, value, low, high)

    def _check_number(self, key: str, value: object, low: float, high: float) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or not low <= value <= high
        ):
            raise self.error(key, value, f"a number in [{low}, {high}]")
        return float(value)

    def numbers(self, key: str, length: int, low: float, high: float, default=...) -> tuple:
        value = self.raw(key, default)
        if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != length:
            raise self.error(key, value, f"a list of {length} numbers in [{low}, {high}]")
        return tuple(self._check_number(f"{key}[{i}]", v, low, high) for i, v in enumerate(value))

    def strings(self, key: str, length: int | None = None) -> tuple[str, ...]:
        value = self.raw(key)
        if (
            not isinstance(value, Sequence)
            or isinstance(value, str)
            or (length is not None and len(value) != length)
            or not value
        ):
            wanted = f"a list of {length} strings" if length else "a non-empty list of strings"
            raise self.error(key, value, wanted)
        for i, item in enumerate(value):
            if not isinstance(item, str) or not item:
                raise self.error(f"{key}[{i}]", item, "a non-empty string")
        if len(set(value)) != len(value):
            raise self.error(key, value, "a list without duplicates")
        return tuple(value)

    def finish(self) -> None:
        unknown = [k for k in self._data if k not in self._read]
        if unknown:
            raise self.error(
                str(unknown[0]), self._data[unknown[0]],
                "known keys only: " + ", ".join(sorted(self._read)),
            )
