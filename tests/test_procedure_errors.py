"""Every way a procedure file can be wrong gives file, line, field and what was expected."""

import pytest

from bench.procedure import load_procedure
from common.errors import ConfigError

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
    # bounded work: refused from the sizes, before anything is expanded
    ("procedure: p\nsteps:\n  - repeat: {count: 1e9, steps: [{wait: 1 s}]}\n", 3, "steps[0].repeat",
     "more than 100,000 steps (at least 1,000,000,000)"),
    ("procedure: p\nsteps:\n  - repeat: {count: 1000000000, steps: [{wait: 1 s}]}\n", 3, "steps[0].repeat", "bounds.max_steps"),
    ("procedure: p\nsteps:\n  - sweep:\n      variable: a\n      values: {from: 0 deg, to: 1e15 deg, step: 1 deg}\n"
     "      steps: [{wait: 1 s}]\n", 3, "steps[0].sweep", "sweep of 1,000,000,000,000,001 values"),
    ("procedure: p\nsteps:\n  - sweep:\n      variable: a\n      values: {from: 0 deg, to: 1 deg, count: 1e12}\n"
     "      steps: [{wait: 1 s}]\n", 3, "steps[0].sweep", "bounds.max_steps"),
    ("procedure: p\nsteps:\n  - repeat:\n      count: 1000\n      steps:\n        - repeat: {count: 1000, steps: [{wait: 1 s}]}\n",
     3, "steps[0].repeat", "at least 1,000,000"),
    ("procedure: p\nsteps:\n  - sweep:\n      variable: a\n      values: [1 s, 2 s]\n      both_signs: true\n      steps:\n"
     "        - repeat: {count: 30000, steps: [{wait: 1 s}]}\n", 3, "steps[0].sweep", "at least 120,000"),
    ("procedure: p\nsteps:\n  - sweep: {variable: a, values: {from: 0 deg, to: 1 deg, step: 1e-320 deg}, steps: [{wait: 1 s}]}\n",
     3, "values.step", "too small"),
    ("procedure: p\nsteps:\n  - repeat: {count: 5, steps: []}\n", 3, "repeat.steps", "at least 1 item"),
    ("procedure: p\nsteps:\n  - repeat: {count: 1e400, steps: [{wait: 1 s}]}\n", 3, "repeat.count", "finite"),
    ("procedure: p\nsteps:\n  - repeat: {count: .nan, steps: [{wait: 1 s}]}\n", 3, "repeat.count", "finite"),
    ("procedure: p\nsteps:\n  - wait: 1e9 h\n", 3, "steps[0].wait.duration", "longer than bounds.max_step_duration = 24 h"),
    ("procedure: p\nsteps:\n  - wait: inf s\n", 3, "steps[0].wait.duration", "expected a duration"),
    ("procedure: p\nsteps:\n  - wait: 1.0e400 s\n", 3, "steps[0].wait.duration", "finite"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 0 deg}, record: 25 h}\n", 3, "position.record", "max_step_duration"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 0 deg}, settle: {time: 2 d}}\n", 3, "settle.time",
     "max_step_duration"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 0 deg}, settle: {timeout: 1e9 s}}\n", 3, "settle.timeout",
     "max_step_duration"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 0.001 deg/s, revolutions: 1}\n", 3, "rate.revolutions",
     "a record of 1 revolutions of 100 h"),
    ("procedure: p\nsteps:\n  - rate: {axis: outer, rate: 1e-9 deg/s, record: 1 s, whole_revolutions: true}\n", 3,
     "rate.rate", "rounded up to whole revolutions"),
    ("procedure: p\nsteps:\n  - position: {angles: {outer: 1e300 deg}}\n", 3, "angles.outer", "from -360 deg to 360 deg"),
    ("procedure: p\nsteps:\n  - position: {attitude: {up: +z, tilt_about: +x, tilt: nan deg}}\n", 3, "attitude.tilt",
     "expected an angle"),
    ("procedure: p\nsteps:\n  - position: {attitude: {up: +z, turn: 1e400 deg}}\n", 3, "attitude.turn", "finite"),
    ("procedure: p\nsteps:\n  - sweep: {variable: a, values: [1e400 deg], steps: [{wait: 1 s}]}\n", 3, "values[0]", "finite"),
    # the bounds block: itself bounded
    ("procedure: p\nbounds: {max_steps: 2000000}\nsteps:\n  - wait: 1 s\n", 2, "bounds.max_steps", "at most 1e+06"),
    ("procedure: p\nbounds: {max_step_duration: 8 d}\nsteps:\n  - wait: 1 s\n", 2, "bounds.max_step_duration",
     "at most 168 h"),
    ("procedure: p\nbounds: {max_duration: 0 s}\nsteps:\n  - wait: 1 s\n", 2, "bounds.max_duration", "above 0 h"),
    ("procedure: p\nbounds: {max_stepz: 10}\nsteps:\n  - wait: 1 s\n", 2, "bounds.max_stepz", "did you mean 'max_steps'"),
    ("procedure: p\nbounds: {max_steps: 2}\nsteps:\n  - wait: 1 s\n  - wait: 2 s\n  - wait: 3 s\n", 6, "steps[2].wait",
     "more than 2 steps"),
    # names are data
    ("procedure: '<script>alert(1)</script>'\nsteps:\n  - wait: 1 s\n", 1, "procedure", "holds '<', '>'"),
    ("procedure: " + "x" * 300 + "\nsteps:\n  - wait: 1 s\n", 1, "procedure", "300 characters long"),
    ("procedure: ''\nsteps:\n  - wait: 1 s\n", 1, "procedure", "is empty"),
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


def test_a_huge_repeat_is_refused_at_once_not_after_filling_memory(write):
    import time

    path = write("p.yaml", "procedure: p\nsteps:\n  - repeat:\n      count: 1e15\n      steps:\n"
                           "        - sweep: {variable: a, values: {from: 0 s, to: 1e15 s, step: 1 s}, steps: [{wait: 1 s}]}\n")
    start = time.perf_counter()
    with pytest.raises(ConfigError, match="bounds.max_steps"):
        load_procedure(path)
    assert time.perf_counter() - start < 0.5


def test_bounds_can_be_raised_up_to_their_caps(write):
    body = "steps:\n  - repeat: {count: 3, steps: [{wait: 30 h}]}\n"
    with pytest.raises(ConfigError, match="max_step_duration"):
        load_procedure(write("p.yaml", "procedure: p\n" + body))
    proc = load_procedure(write("q.yaml", "procedure: q\nbounds: {max_steps: 3, max_step_duration: 48 h, max_duration: 14 d}\n" + body))
    assert len(proc.steps) == 3 and proc.steps[0].record == 30 * 3600
    assert (proc.bounds.max_steps, proc.bounds.max_step_duration, proc.bounds.max_duration) == (3, 48 * 3600, 14 * 86400)


def test_the_outermost_bounds_govern_included_files(write):
    write("inner.yaml", "procedure: inner\nbounds: {max_steps: 1000}\nsteps:\n  - repeat: {count: 5, steps: [{wait: 1 s}]}\n")
    with pytest.raises(ConfigError, match="more than 4 steps") as info:
        load_procedure(write("outer.yaml", "procedure: outer\nbounds: {max_steps: 4}\nsteps:\n  - include: inner.yaml\n"))
    assert info.value.file.endswith("inner.yaml") and info.value.line == 4


def test_an_included_file_is_read_and_stored_once_however_often_it_is_included(write):
    write("inner.yaml", "procedure: inner\nsteps:\n  - wait: 1 s\n")
    proc = load_procedure(write("outer.yaml", "procedure: outer\nsteps:\n  - repeat: {count: 50, steps: [{include: inner.yaml}]}\n"))
    assert len(proc.steps) == 50 and len(proc.files) == 2


def test_an_included_file_without_steps_is_refused(write):
    write("inner.yaml", "procedure: inner\nsteps: []\n")
    with pytest.raises(ConfigError, match="has no steps") as info:
        load_procedure(write("outer.yaml", "procedure: outer\nsteps:\n  - repeat: {count: 90000, steps: [{include: inner.yaml}]}\n"))
    assert info.value.line == 3


def test_an_included_file_name_is_checked_too(write):
    write("inner.yaml", "procedure: 'a & b'\nsteps:\n  - wait: 1 s\n")
    with pytest.raises(ConfigError, match="holds '&'") as info:
        load_procedure(write("outer.yaml", "procedure: outer\nsteps:\n  - include: inner.yaml\n"))
    assert info.value.file.endswith("inner.yaml") and info.value.line == 1


@pytest.mark.parametrize("make, inner_error", [
    (lambda folder: (folder / "inner.yaml").mkdir(), "inner.yaml: is a folder, not a YAML file"),
    (lambda folder: (folder / "inner.yaml").write_bytes(b"procedure: inner\nsteps: \x80\n"), "inner.yaml:2: is not UTF-8 text"),
    (lambda folder: (folder / "inner.yaml").write_text("procedure: inner\nsteps: [\n"), "inner.yaml:3: not valid YAML"),
], ids=["a folder", "not UTF-8", "not YAML"])
def test_an_include_that_cannot_be_loaded_names_the_including_line_and_the_loaders_error(write, tmp_path, make, inner_error):
    make(tmp_path)
    outer = write("outer.yaml", "procedure: outer\nsteps:\n  - wait: 1 s\n  - include: inner.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_procedure(outer)
    err = info.value
    assert (err.file, err.line, err.field) == (str(outer), 4, "steps[1].include"), str(err)
    assert err.message.startswith(f"cannot include {tmp_path}/") and inner_error in err.message, str(err)
