"""Broken and hostile YAML files (procedure, station, limits all load through
common/yamlfile.py): a clear error naming the file and the line, never a
traceback, a hang or unbounded memory."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import yamlfile
from bench.procedure import load_procedure
from bench.station import load_station
from common.errors import ConfigError
from tests.conftest import BUILTIN_STATION

GOOD = "procedure: p\nsteps:\n  - wait: 1 s\n"


def bytes_file(tmp_path: Path, data: bytes, name="p.yaml") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def error_of(loader, path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loader(path)
    assert info.value.file == str(path)
    return info.value


@pytest.mark.parametrize("loader", [load_procedure, load_station])
def test_a_nul_byte_names_file_line_and_column(tmp_path, loader):
    text = GOOD if loader is load_procedure else BUILTIN_STATION
    key = "steps:" if loader is load_procedure else "station:"
    line = text[:text.index(key)].count("\n") + 1
    err = error_of(loader, bytes_file(tmp_path, text.replace(key, key[:4] + "\0" + key[4:]).encode()))
    assert err.line == line and "U+0000 (NUL)" in err.message and "column 5" in err.message


@pytest.mark.parametrize("char", ["\x07", "\x1b", "\x7f", "\ufffe"])
def test_other_control_characters_are_refused_with_their_line(tmp_path, char):
    err = error_of(load_procedure, bytes_file(tmp_path, f"procedure: p\nsteps:\n  - wait: 1 s{char}\n".encode()))
    assert err.line == 3 and f"U+{ord(char):04X}" in err.message


def test_bytes_that_are_not_utf8_name_their_line(tmp_path):
    err = error_of(load_procedure, bytes_file(tmp_path, b"procedure: p\nsteps:\n  - wait: {name: caf\xe9, duration: 1 s}\n"))
    assert err.line == 3 and "not UTF-8" in err.message and "0xE9" in err.message and "column 21" in err.message


def test_a_folder(tmp_path):
    folder = tmp_path / "p.yaml"
    folder.mkdir()
    assert "is a folder" in error_of(load_procedure, folder).message
    assert "is a folder" in error_of(load_station, folder).message


def test_a_pipe_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "p.yaml"
    os.mkfifo(fifo)
    assert "not a regular file" in error_of(load_procedure, fifo).message


def test_an_unreadable_file(tmp_path, monkeypatch):
    path = bytes_file(tmp_path, GOOD.encode())

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", refuse)  # the tests may run as root, for whom chmod 000 changes nothing
    assert error_of(load_procedure, path).message == "cannot be read: permission denied"


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n"])
def test_an_empty_file(tmp_path, text):
    err = error_of(load_procedure, bytes_file(tmp_path, text.encode()))
    assert err.line == 1 and "empty" in err.message


@pytest.mark.parametrize("loader", [load_procedure, load_station])
@pytest.mark.parametrize("text, got", [("- procedure: p\n- steps: []\n", "a list"), ("just text\n", "'just text'")])
def test_a_list_or_a_scalar_instead_of_a_mapping(tmp_path, loader, text, got):
    err = error_of(loader, bytes_file(tmp_path, text.encode()))
    assert err.line == 1 and "expected a mapping" in err.message and got in err.message


def test_a_huge_file_is_refused_before_it_is_parsed(tmp_path):
    path = bytes_file(tmp_path, (GOOD + "# padding\n" * (yamlfile.MAX_FILE_BYTES // 10 + 1)).encode())
    start = time.perf_counter()
    err = error_of(load_procedure, path)
    assert "larger than 1,000,000 bytes" in err.message and time.perf_counter() - start < 1.0


def test_an_alias_bomb_is_refused_at_once(tmp_path):
    """Nine levels of ten aliases: a billion values if expanded."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    lines += ["procedure: p", "steps:", "  - wait: 1 s", ""]
    start = time.perf_counter()
    err = error_of(load_procedure, bytes_file(tmp_path, "\n".join(lines).encode()))
    assert "aliases" in err.message and "1,000,000" in err.message
    assert err.line is not None and 2 <= err.line <= 10
    assert time.perf_counter() - start < 2.0


def test_a_few_aliases_are_fine(tmp_path):
    path = bytes_file(tmp_path, b"procedure: p\nsteps:\n  - wait: &w {duration: 1 s}\n  - wait: *w\n")
    assert len(load_procedure(path).steps) == 2


@pytest.mark.parametrize("text, message", [
    ("procedure: p\nsteps: " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    ("procedure: p\n---\nsteps: []\n", "not valid YAML"),
    ("procedure: p\n? [a, b]\n: 1\nsteps:\n  - wait: 1 s\n", "a mapping key must be a name"),
    ("procedure: p\nsteps:\n  - repeat: {count: " + "9" * 5000 + ", steps: [{wait: 1 s}]}\n", "cannot be read"),
    ("procedure: !!python/object:os.system p\nsteps: []\n", "not valid YAML"),
])
def test_other_malformed_yaml(tmp_path, text, message):
    assert message in error_of(load_procedure, bytes_file(tmp_path, text.encode())).message


def test_the_cli_reports_a_nul_byte_without_a_traceback(tmp_path):
    path = bytes_file(tmp_path, b"procedure: p\0\nsteps:\n  - wait: 1 s\n")
    station = bytes_file(tmp_path, ("station: s\0\n" + BUILTIN_STATION.split("\nstation:", 1)[1].split("\n", 1)[1]).encode(), "st.yaml")
    for args in (["plan", str(path)], ["plan", str(tmp_path / "good.yaml"), "--station", str(station)]):
        (tmp_path / "good.yaml").write_text(GOOD)
        done = subprocess.run([sys.executable, "-m", "bench", *args], capture_output=True, text=True, cwd=tmp_path)
        assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
        assert "yaml:1: holds the character U+0000" in done.stderr, done.stderr
