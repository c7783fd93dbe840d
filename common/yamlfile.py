"""YAML input with file and line kept for every field.

Procedure and station files are read through :class:`Node`, which knows where
each value came from, so every schema error can name file, line and field.
Sweep variables (``$name`` as a whole value, ``${name}`` inside text) are
resolved here too, because the error for an undefined variable belongs to the
line that uses it.

Every bench YAML file (procedure, station, limits) is read here, so the
guards against hostile or broken files live here too: at most
:data:`MAX_FILE_BYTES`, UTF-8 text without control characters, one document,
and at most :data:`MAX_VALUES` values once aliases are expanded (an "alias
bomb" of a few lines would otherwise expand to billions).
"""

from __future__ import annotations

import difflib
import math
import re
import stat
import unicodedata
from collections.abc import Hashable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import yaml

from common.errors import ConfigError
from common.units import Dim, Quantity, UnitError, parse_quantity

MAX_FILE_BYTES = 1_000_000
"""Largest YAML file read: the shipped files are a few kB; PyYAML reads ~0.2 MB/s."""
MAX_VALUES = 1_000_000
"""Most YAML values (scalars, lists, mappings) a file may hold with its aliases expanded."""
# What YAML 1.1 allows in a stream (PyYAML's own check, which reports no line).
_NON_PRINTABLE = re.compile("[^\x09\x0A\x0D\x20-\x7E\x85\xA0-\uD7FF\uE000-\uFFFD\U00010000-\U0010FFFF]")
_PLAIN_NUMBER = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")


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
        if not isinstance(key, Hashable):
            raise ConfigError(loader.name, line, "", "a mapping key must be a name, not a list or mapping")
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
    _check_characters(text, file)
    loader = _Loader(text)
    loader.name = file
    try:
        node = loader.get_single_node()
        if node is not None:
            _check_expansion(node, file)
        data = loader.construct_document(node) if node is not None else None
    except ConfigError:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else None
        raise ConfigError(file, line, "", f"not valid YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(file, None, "", f"not valid YAML: {exc}") from None
    except RecursionError:
        raise ConfigError(file, None, "", "not valid YAML for the bench: lists or mappings nested too deeply") from None
    except (ValueError, OverflowError) as exc:  # a scalar YAML's own constructors cannot convert (a 5000-digit int, a bad date)
        raise ConfigError(file, None, "", f"not valid YAML: a value cannot be read ({exc})") from None
    finally:
        loader.dispose()
    if data is None:
        raise ConfigError(file, 1, "", "the file is empty")
    return Node(data, file, getattr(data, "line", 1), "")


def _check_characters(text: str, file: str) -> None:
    bad = _NON_PRINTABLE.search(text)
    if bad is None:
        return
    line = text.count("\n", 0, bad.start()) + 1
    column = bad.start() - (text.rfind("\n", 0, bad.start()) + 1) + 1
    char = bad.group()
    name = unicodedata.name(char, "") or {"\0": "NUL"}.get(char, "a control character")
    raise ConfigError(file, line, "", f"holds the character U+{ord(char):04X} ({name}) at column {column}; "
                                      "a YAML file is text without control characters")


def _check_expansion(root: yaml.Node, file: str) -> None:
    """Refuse a node graph that expands to more than MAX_VALUES values.

    An alias (``*name``) makes the composed graph a DAG: the count is memoised
    per node, so the check costs one visit per node however large the
    expansion would be."""
    sizes: dict[int, int] = {}

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key not in sizes:
            sizes[key] = 0  # a recursive alias (&a [*a]) counts once
            if isinstance(node, yaml.SequenceNode):
                total = 1 + sum(size(child) for child in node.value)
            elif isinstance(node, yaml.MappingNode):
                total = 1 + sum(size(k) + size(v) for k, v in node.value)
            else:
                total = 1
            if total > MAX_VALUES:
                raise ConfigError(file, node.start_mark.line + 1, "",
                                  f"expands to more than {MAX_VALUES:,} values once its aliases (*name) are expanded; "
                                  "bench files are far smaller (is this an alias bomb?)")
            sizes[key] = total
        return sizes[key]

    size(root)


def load_file(path: str | Path) -> tuple["Node", str]:
    """Read a YAML file; returns the root node and the file's text.

    Refuses (ConfigError naming the file, and the line where there is one) a
    missing or unreadable path, a folder or device, more than MAX_FILE_BYTES,
    bytes that are not UTF-8, control characters, and aliases that expand too far."""
    path = Path(path)
    try:
        info = path.stat()
        if stat.S_ISDIR(info.st_mode):
            raise ConfigError(str(path), None, "", "is a folder, not a YAML file")
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(str(path), None, "", "is not a regular file (a device or a pipe?); give a YAML file")
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(str(path), None, "", "no such file") from None
    except PermissionError:
        raise ConfigError(str(path), None, "", "cannot be read: permission denied") from None
    except OSError as exc:
        raise ConfigError(str(path), None, "", f"cannot be read: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(str(path), None, "", f"is larger than {MAX_FILE_BYTES:,} bytes; a bench YAML file is a few kB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(str(path), line, "", f"is not UTF-8 text: byte 0x{data[exc.start]:02X} at column {column}") from None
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

    def number(self, integer: bool = False, minimum: float | None = None, maximum: float | None = None) -> float:
        """A plain finite number (a whole one if ``integer``) within [minimum, maximum].

        ``1e9`` is a string to YAML 1.1 (it wants ``1.0e9``); it is read as the
        number anyone writing it means, and so is a whole float such as ``3.0``."""
        value = raw = self.value
        if isinstance(value, str) and _PLAIN_NUMBER.fullmatch(value.strip()):
            value = float(value)
        if isinstance(value, float) and not math.isfinite(value):
            raise self.error(f"expected a finite number, got {_describe(raw)}")
        if integer and isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
            value = int(value)
        ok = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise self.error(f"expected {'a whole number' if integer else 'a number'}, got {_describe(raw)}")
        if minimum is not None and value < minimum:
            raise self.error(f"expected a value of at least {minimum:g}, got {_describe(raw)}")
        if maximum is not None and value > maximum:
            raise self.error(f"expected a value of at most {maximum:g}, got {_describe(raw)}")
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
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
