"""The layers of docs/architecture.md: who may import whom. Every import in
every module is read (at module level and inside functions), so that a new
one that runs back up into the application fails here."""

from __future__ import annotations

import ast

import pytest

from tests.conftest import ROOT

# package -> the project's packages its modules may import (itself included)
ALLOWED = {
    "common": {"common"},
    "analysis": {"analysis", "common"},
    "drivers": {"drivers", "analysis", "common"},
    "reports": {"reports", "analysis", "common"},
    "bench": {"bench", "drivers", "reports", "analysis", "common"},
    "station_app": {"station_app", "bench", "drivers", "reports", "analysis", "common"},
}
# the one way up: the CLI's `bench serve` starts the station app, which sits above the application
EXCEPTIONS = {("bench/cli.py", "station_app")}


def project_imports(path):
    """(line, imported project package) of every import in the module at ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in ALLOWED:
                yield node.lineno, top


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_no_module_imports_a_layer_above_its_own(package):
    modules = sorted((ROOT / package).rglob("*.py"))
    assert modules
    wrong = [f"{m.relative_to(ROOT)}:{line} imports {top}" for m in modules for line, top in project_imports(m)
             if top not in ALLOWED[package] and (m.relative_to(ROOT).as_posix(), top) not in EXCEPTIONS]
    assert not wrong, "\n".join(wrong)


def test_the_rule_sees_imports_inside_functions(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import numpy\n\ndef f():\n    from bench.runstore import RunReader\n")
    assert list(project_imports(module)) == [(4, "bench")]


def test_only_the_run_store_touches_hdf5():
    """The sequencer publishes events and the run store writes them: no other module imports h5py."""
    users = []
    for package in ALLOWED:
        for module in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(module.read_text(), filename=str(module))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                    [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
                if any(n.split(".")[0] == "h5py" for n in names):
                    users.append(str(module.relative_to(ROOT)))
    assert sorted(set(users)) == ["bench/runstore.py"]
