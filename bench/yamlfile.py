"""YAML input with file and line kept for every field.

Procedure and station files are read through :class:`Node`, which knows where
each value came from, so every schema error can name file, line and field.
Sweep variables (``$name`` as a whole value, ``${name}`` inside text) are
resolved here too, because the error for an undefined variable belongs to the
line that uses it.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import yaml

from bench.errors import ConfigError
from bench.units import Dim, Quantity, UnitError, parse_quantity


class _Map(dict):
    line: int = 0
    key_lines: dict[Any, int]


class _Seq(list):
    line: int = 0
    item_lines: list[int]


class _Loader(yaml.SafeLoader):
    pass


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> _Map:
    loader.flatten_mapping(node)
    result = _Map()
    result.line = node.start_mark.line + 1
    result.key_lines = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        if key in result:
            raise ConfigError(loader.name, line, str(key), f"duplicate key (first given on line {result.key_lines[key]})")
        result[key] = loader.construct_object(value_node, deep=True)
        result.key_lines[key] = line
    return result


def _construct_sequence(loader: _Loader, node: yaml.SequenceNode) -> _Seq:
    result = _Seq(loader.construct_object(child, deep=True) for child in node.value)
    result.line = node.start_mark.line + 1
    result.item_lines = [child.start_mark.line + 1 for child in node.value]
    return result


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def load_text(text: str, file: str) -> "Node":
    """Parse YAML ``text`` (named ``file`` in errors) into a root :class:`Node`."""
    loader = _Loader(text)
    loader.name = file
    try:
        data = loader.get_single_data()
    except ConfigError:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else None
        raise ConfigError(file, line, "", f"not valid YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(file, None, "", f"not valid YAML: {exc}") from None
    finally:
        loader.dispose()
    if data is None:
        raise ConfigError(file, 1, "", "the file is empty")
    return Node(data, file, getattr(data, "line", 1), "")


def load_file(path: str | Path) -> tuple["Node", str]:
    """Read a YAML file; returns the root node and the file's text."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), None, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), None, "", f"cannot be read: {exc}") from None
    return load_text(text, str(path)), text


_WHOLE_VAR = re.compile(r"^\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?$")
_INNER_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


class Node:
    """One value of a YAML file with its origin (file, line, dotted field path).

    ``env`` holds the sweep variables in scope; a scalar written ``$name`` is
    replaced by the variable's value when read.
    """

    def __init__(self, value: Any, file: str, line: int, field: str, env: Mapping[str, Any] | None = None):
        self.raw = value
        self.file = file
        self.line = line
        self.field = field
        self.env: Mapping[str, Any] = env or {}

    # -- errors -------------------------------------------------------------------------------------
    def error(self, message: str) -> ConfigError:
        return ConfigError(self.file, self.line, self.field or "(top level)", message)

    def with_env(self, env: Mapping[str, Any]) -> "Node":
        return Node(self.raw, self.file, self.line, self.field, {**self.env, **env})

    # -- value access ---------------------------------------------------------------------------------
    @property
    def value(self) -> Any:
        raw = self.raw
        if isinstance(raw, str):
            m = _WHOLE_VAR.match(raw.strip())
            if m:
                name = m.group(1)
                if name not in self.env:
                    raise self.error(f"undefined variable ${name}" + self._known_vars())
                return self.env[name]
        return raw

    def _known_vars(self) -> str:
        return f" (defined here: {', '.join('$' + k for k in self.env)})" if self.env else " (no sweep variable is in scope)"

    def is_mapping(self) -> bool:
        return isinstance(self.value, dict)

    def is_sequence(self) -> bool:
        return isinstance(self.value, list)

    def _child(self, key: Any, value: Any, line: int) -> "Node":
        field = f"{self.field}.{key}" if self.field else str(key)
        return Node(value, self.file, line, field, self.env)

    def mapping(self, allowed: Iterable[str], required: Iterable[str] = ()) -> "Node":
        """Check that this is a mapping with only ``allowed`` keys and all ``required`` ones."""
        value = self.value
        allowed = list(allowed)
        if not isinstance(value, dict):
            raise self.error(f"expected a mapping with keys {', '.join(allowed)}, got {_describe(value)}")
        lines = getattr(value, "key_lines", {})
        for key in value:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; expected one of {', '.join(allowed)}"
                raise ConfigError(self.file, lines.get(key, self.line), self._child(key, None, 0).field, f"unknown field{hint}")
        for key in required:
            if key not in value:
                raise self.error(f"missing required field {key!r}")
        return self

    def keys(self) -> list[str]:
        value = self.value
        if not isinstance(value, dict):
            raise self.error(f"expected a mapping, got {_describe(value)}")
        return list(value.keys())

    def get(self, key: str) -> "Node | None":
        value = self.value
        if not isinstance(value, dict):
            raise self.error(f"expected a mapping, got {_describe(value)}")
        if key not in value:
            return None
        return self._child(key, value[key], getattr(value, "key_lines", {}).get(key, self.line))

    def __getitem__(self, key: str) -> "Node":
        child = self.get(key)
        if child is None:
            raise self.error(f"missing required field {key!r}")
        return child

    def __contains__(self, key: str) -> bool:
        value = self.value
        return isinstance(value, dict) and key in value

    def items(self) -> Iterator[tuple[str, "Node"]]:
        value = self.value
        if not isinstance(value, dict):
            raise self.error(f"expected a mapping, got {_describe(value)}")
        for key in value:
            yield key, self[key]

    def seq(self, min_items: int = 0) -> list["Node"]:
        value = self.value
        if not isinstance(value, list):
            raise self.error(f"expected a list, got {_describe(value)}")
        if len(value) < min_items:
            raise self.error(f"expected at least {min_items} item(s), got {len(value)}")
        lines = getattr(value, "item_lines", [self.line] * len(value))
        return [Node(v, self.file, lines[i], f"{self.field}[{i}]", self.env) for i, v in enumerate(value)]

    # -- typed scalars ----------------------------------------------------------------------------
    def text(self) -> str:
        value = self.value
        if isinstance(value, Quantity):
            return value.text
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise self.error(f"expected text, got {_describe(value)}")
        text = str(value)

        def sub(m: re.Match) -> str:
            name = m.group(1)
            if name not in self.env:
                raise self.error(f"undefined variable ${{{name}}}" + self._known_vars())
            return str(self.env[name])

        return _INNER_VAR.sub(sub, text)

    def quantity(self, dim: Dim) -> Quantity:
        try:
            return parse_quantity(self.value, dim)
        except UnitError as exc:
            raise self.error(str(exc)) from None

    def si(self, dim: Dim) -> float:
        return self.quantity(dim).value

    def number(self, integer: bool = False, minimum: float | None = None) -> float:
        value = self.value
        ok = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise self.error(f"expected {'a whole number' if integer else 'a number'}, got {_describe(value)}")
        if minimum is not None and value < minimum:
            raise self.error(f"expected a value of at least {minimum}, got {value}")
        return value

    def boolean(self) -> bool:
        value = self.value
        if not isinstance(value, bool):
            raise self.error(f"expected true or false, got {_describe(value)}")
        return value

    def choice(self, options: Iterable[str]) -> str:
        options = list(options)
        value = self.value
        if value not in options:
            close = difflib.get_close_matches(str(value), options, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.error(f"expected one of {', '.join(options)}, got {_describe(value)}{hint}")
        return value


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "nothing"
    return repr(value)
