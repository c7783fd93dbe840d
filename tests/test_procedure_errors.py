"""Every way a procedure file can be wrong gives file, line, field and what was expected."""

import pytest

from bench.errors import ConfigError
from bench.procedure import load_procedure

GOOD_HEAD = "procedure: p\nsteps:\n"


def error_of(write, body: str, name="p.yaml") -> ConfigError:
    path = write(name, body)
    with pytest.raises(ConfigError) as info:
        load_procedure(path)
    err = info.value
    assert err.file == str(path)
    return err


CASES = [
    # (yaml, line, field fragment, message fragment)
    ("procedure: p\nsteps: [\n", 3, "", "not valid YAML"),
    ("", 1, "", "empty"),
    ("procedure: p\n", 1, "(top level)", "missing required field 'steps'"),
    ("procedure: p\nstep: []\n", 2, "step", "did you mean 'steps'"),
    ("procedure: p\nsteps: []\n", 1, "(top level)", "no steps"),
    ("procedure: p\nsteps:\n  - move: {angles: {outer: 0 deg}}\n", 3, "steps[0].move", "unknown field"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 10 s}}\n", 3, "steps[0].position.angles.outer", "expected an angle"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 10}}\n", 3, "steps[0].position.angles.outer", "bare number"),
    ("procedure: p\nsteps:\n  - position: {}\n", 3, "steps[0].position", "exactly one of 'angles'"),
    ("procedure: p\nsteps:\n  - position:\n      attitude: {up: +w}\n", 4, "steps[0].position.attitude.up", "expected an axis"),
    ("procedure: p\nsteps:\n  - position:\n      attitude: {up: +x, tilt_about: -x, tilt: 1 deg}\n", 4,
     "attitude.tilt_about", "perpendicular"),
    ("procedure: p\nsteps:\n  - position:\n      attitude: {up: +x, tilt: 1 deg}\n", 4, "attitude", "go together"),
    ("procedure: p\nsteps:\n  - position:\n      angles: {outer: 0 deg}\n      record: -1 s\n", 5, "record", "negative"),
    ("procedure: p\nsteps:\n  - position:\n      angles: {outer: 0 deg}\n      settle: {tolerance: 0 deg}\n", 5,
     "settle.tolerance", "positive"),
    ("procedure: p\nsteps:\n  - position:\n      angles: {outer: 0 deg}\n      settle: {tolerence: 1 deg}\n", 5,
     "settle.tolerence", "did you mean 'tolerance'"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer}\n", 3, "steps[0].rate", "missing required field 'rate'"),
    ("procedure: p\nsteps:\n  - rate: {rate: 10 deg/s}\n", 3, "steps[0].rate", "exactly one of 'axis'"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 10 deg}\n", 3, "rate.rate", "angular rate"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 0 deg/s, revolutions: 2}\n", 3, "rate.rate", "non-zero"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 1 deg/s, revolutions: 2, record: 3 s}\n", 3, "steps[0].rate",
     "not both"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 1 deg/s, acceleration: -1 deg/s^2}\n", 3, "acceleration",
     "positive"),
    ("procedure: p\nsteps:\n  - wait: 5 deg\n", 3, "steps[0].wait.duration", "duration"),
    ("procedure: p\nsteps:\n  - wait: 0 s\n", 3, "wait.duration", "positive"),
    ("procedure: p\nsteps:\n  - prompt: {name: x}\n", 3, "steps[0].prompt", "missing required field 'message'"),
    ("procedure: p\nsteps:\n  - prompt: {message: m, fixture: {mount: {x: +x, y: +x, z: +z}}}\n", 3,
     "prompt.fixture.mount", "right-handed"),
    ("procedure: p\nsteps:\n  - sweep: {variable: a, values: [1 deg, 2 s], steps: []}\n", 3, "values[1]", "same kind"),
    ("procedure: p\nsteps:\n  - sweep: {variable: a, values: {from: 0 deg, to: 10 deg}, steps: []}\n", 3,
     "sweep.values", "exactly one of 'step' or 'count'"),
    ("procedure: p\nsteps:\n  - sweep: {variable: a, values: {from: 0 deg, to: 10 deg, step: -1 deg}, steps: []}\n", 3,
     "values.step", "towards 'to'"),
    ("procedure: p\nsteps:\n  - sweep: {variable: 2a, values: [1 deg], steps: []}\n", 3, "sweep.variable", "variable name"),
    ("procedure: p\nsteps:\n  - sweep:\n      variable: a\n      values: [1 deg]\n      steps:\n"
     "        - position: {angles: {outer: $b}}\n", 7, "angles.outer", "undefined variable $b (defined here: $a)"),
    ("procedure: p\nsteps:\n  - position: {name: 'at ${q}', angles: {outer: 0 deg}}\n", 3, "position.name",
     "undefined variable ${q}"),
    ("procedure: p\nsteps:\n  - repeat: {count: 0, steps: []}\n", 3, "repeat.count", "at least 1"),
    ("procedure: p\nsteps:\n  - include: nothere.yaml\n", 3, "steps[0].include", "does not exist"),
    ("procedure: p\ndefaults:\n  position: {acceleration: 1 deg/s^2}\nsteps:\n  - wait: 1 s\n", 3,
     "defaults.position.acceleration", "unknown field"),
    ("procedure: p\nsteps:\n  - wait: 1 s\n    position: {angles: {outer: 0 deg}}\n", 3, "steps[0]", "one key"),
    ("procedure: p\nprocedure: q\nsteps:\n  - wait: 1 s\n", 2, "procedure", "duplicate key (first given on line 1)"),
]


@pytest.mark.parametrize("text, line, field, message", CASES)
def test_procedure_errors_name_line_field_and_expectation(write, text, line, field, message):
    err = error_of(write, text)
    assert err.line == line, str(err)
    assert field in err.field, str(err)
    assert message in err.message, str(err)
    assert str(err).startswith(f"{err.file}:{line}: ")


def test_errors_in_an_included_file_name_that_file(write):
    inner = write("inner.yaml", "procedure: inner\nsteps:\n  - wait: 3 deg\n")
    outer = write("outer.yaml", "procedure: outer\nsteps:\n  - wait: 1 s\n  - include: inner.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_procedure(outer)
    assert info.value.file == str(inner) and info.value.line == 3


def test_include_cycles_are_refused(write):
    a = write("a.yaml", "procedure: a\nsteps:\n  - include: b.yaml\n")
    b = write("b.yaml", "procedure: b\nsteps:\n  - include: a.yaml\n")
    with pytest.raises(ConfigError, match="includes itself") as info:
        load_procedure(a)
    assert info.value.file == str(b) and info.value.line == 3


def test_missing_procedure_file():
    with pytest.raises(ConfigError, match="no such file"):
        load_procedure("/nonexistent/procedure.yaml")
