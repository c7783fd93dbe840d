"""Compiling procedures against stations: attitudes, limits, reachability, durations."""

import math
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.attitude import solve_attitude
from bench.plan import compile_plan
from bench.procedure import PositionSpec, PromptSpec, load_procedure
from bench.station import load_station
from tests.conftest import ONE_AXIS, PROCEDURES, with_axes


def body_to_base(station, angles, mount=None):
    """Independent of the solver: compose scipy rotations along the chain."""
    r = Rotation.identity()
    for cfg, angle in zip(station.table.axes, angles):
        r = r * Rotation.from_rotvec(np.array(cfg.axis) * angle)
    return r * (mount or station.imus[0].mount)


def up_in_body(station, angles, mount=None):
    return body_to_base(station, angles, mount).inv().apply([0.0, 0.0, 1.0])


def variant(station_text, write, old, new, name="station.yaml"):
    assert old in station_text
    return load_station(write(name, station_text.replace(old, new)))


TILT_TURN = """
    - {name: tilt, axis: +x, range: [-180 deg, 180 deg], rate_limit: 100 deg/s, acceleration_limit: 100 deg/s^2}
    - {name: turn, axis: +z, range: continuous, rate_limit: 1000 deg/s, acceleration_limit: 500 deg/s^2}
"""


def test_multiposition_is_27_positions_in_three_sweeps_through_gravity(station):
    plan = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), station)
    assert plan.ok and len(plan.steps) == 27
    assert all(s.kind == "position" and s.record == 10.0 for s in plan.steps)
    for sweep, (axis, about) in enumerate([(0, 2), (1, 0), (2, 1)]):
        for k in range(9):
            phi = math.radians(22.5 * k)
            step = plan.steps[9 * sweep + k]
            up = up_in_body(station, step.targets)
            # start with `axis` up, turn about body `about` by phi: up rotates by -phi about it
            expected = Rotation.from_rotvec(-np.eye(3)[about] * phi).apply(np.eye(3)[axis])
            assert np.allclose(up, expected, atol=1e-12), (step.name, up, expected)
            assert abs(up[about]) < 1e-12  # the sweep axis stays horizontal


def test_multirate_turns_each_imu_axis_about_itself_at_20_rates(station):
    plan = compile_plan(load_procedure(PROCEDURES / "multirate.yaml"), station)
    assert plan.ok
    assert sum(s.kind == "rate" for s in plan.steps) == 60
    body_rates: dict[str, list[float]] = {}
    targets = None
    for s in plan.steps:
        if s.kind == "position":
            targets = s.targets
            continue
        i = station.table.axis_names.index(s.rate_axis)
        outer = body_to_base(station, tuple(targets[:i]) + (0.0,) * (3 - i), Rotation.identity())
        omega_base = outer.apply(station.table.axes[i].axis) * s.rate
        omega_body = body_to_base(station, targets).inv().apply(omega_base)
        body_axis = np.eye(3)["xyz".index(s.about[-1])]
        assert np.allclose(np.cross(omega_body, body_axis), 0, atol=1e-12)
        body_rates.setdefault(s.about, []).append(math.degrees(float(omega_body @ body_axis)))
        turns = s.record * abs(s.rate) / (2 * math.pi)
        assert s.record >= 10.0 - 1e-9 and turns == pytest.approx(round(turns), abs=1e-9)
    assert sorted(body_rates) == ["+x", "+y", "+z"]
    expected = [sign * 20.0 * k for k in range(1, 11) for sign in (1, -1)]
    for values in body_rates.values():
        assert np.allclose(values, expected, atol=1e-9)


def test_static_and_calibration_procedures(station):
    static = compile_plan(load_procedure(PROCEDURES / "static.yaml"), station)
    assert static.ok and len(static.steps) == 1 and static.steps[0].record == 7200.0
    assert np.allclose(up_in_body(station, static.steps[0].targets), [0, 0, 1], atol=1e-12)
    cal = compile_plan(load_procedure(PROCEDURES / "calibration.yaml"), station)
    assert cal.ok and len(cal.steps) == 27 + 63
    assert cal.steps[0].tags == ("multiposition",) and cal.steps[-1].tags == ("multirate",)
    assert len(cal.procedure.files) == 3
    assert 900 < cal.estimated_duration < 1500


def test_same_procedure_runs_on_a_two_axis_tilt_turn_table(station_text, write):
    st = load_station(write("station.yaml", with_axes(station_text, TILT_TURN.lstrip("\n"))))
    assert st.chain.n == 2
    plan = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), st)
    assert plan.ok, plan.violations
    reference = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), load_station())
    for step, ref in zip(plan.steps, reference.steps):
        assert np.allclose(up_in_body(st, step.targets), up_in_body(load_station(), ref.targets), atol=1e-12)
        lo, hi = st.table.axes[0].range
        assert lo <= step.targets[0] <= hi


def test_limited_range_is_a_violation_with_the_angle(station_text, write):
    st = variant(station_text, write, "{name: middle, axis: +y, range: continuous",
                 "{name: middle, axis: +y, range: [-45 deg, 45 deg]")
    plan = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), st)
    assert not plan.ok
    assert any("outside its range" in v for v in plan.violations)
    assert all(re.match(r".*multiposition\.yaml:\d+: step \d+ ", v) for v in plan.violations)


def test_rate_acceleration_and_continuity_limits(write, station_text):
    proc = write("p.yaml", """
        procedure: limits
        steps:
          - rate: {axis: outer, rate: 600 deg/s, record: 1 s}
          - position: {angles: {outer: 0 deg, middle: 0 deg, inner: 0 deg}}
          - rate: {axis: middle, rate: 10 deg/s, acceleration: 900 deg/s^2, record: 1 s}
          - position: {angles: {outer: 0 deg}}
          - rate: {axis: sideways, rate: 10 deg/s}
          - position: {angles: {nope: 0 deg}}
    """)
    st = variant(station_text, write, "{name: inner, axis: +x, range: continuous", "{name: inner, axis: +x, range: [-10 deg, 10 deg]")
    plan = compile_plan(load_procedure(proc), st)
    text = "\n".join(plan.violations)
    assert "exceeds axis outer's limit of 500 deg/s" in text
    assert "acceleration 900 deg/s^2 exceeds axis middle's limit of 500 deg/s^2" in text
    assert "axis middle is still turning" in text  # step 3 leaves middle unspecified after its rate step
    assert "no axis 'sideways'" in text and "no axis 'nope'" in text
    proc2 = write("q.yaml", "procedure: q\nsteps:\n  - rate: {axis: inner, rate: 10 deg/s, record: 1 s}\n"
                            "  - position: {angles: {inner: 20 deg}}\n")
    text2 = "\n".join(compile_plan(load_procedure(proc2), st).violations)
    assert "limited range and cannot turn" in text2 and "outside its range [-10, 10] deg" in text2


def test_single_axis_table_needs_fixture_changes(write, station_text):
    st = load_station(write("station.yaml", with_axes(station_text, ONE_AXIS)))
    plan = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), st)
    assert len(plan.violations) >= 24 and "change the fixture with a prompt step" in plan.violations[0]
    proc = write("six.yaml", """
        procedure: six-position
        steps:
          - sweep:
              variable: face
              values: [1, 2]
              steps:
                - prompt:
                    message: "Mount the IMU with x up (face ${face})"
                    fixture: {mount: {x: +z, y: +x, z: +y}}
                - position: {attitude: {up: +x}, record: 2 s}
                - rate: {about: +x, rate: 90 deg/s, revolutions: 1}
    """)
    plan = compile_plan(load_procedure(proc), st)
    assert plan.ok, plan.violations
    assert plan.steps[0].fixture[0][0] == "imu1" and plan.steps[0].message.endswith("(face 1)")
    assert plan.steps[2].rate_axis == "rotary" and plan.steps[2].rate == pytest.approx(math.pi / 2)
    assert plan.steps[2].record == pytest.approx(4.0)


def test_rate_about_an_unaligned_imu_axis_is_refused(write, station_text):
    st = load_station(write("station.yaml", with_axes(station_text, ONE_AXIS)))
    proc = write("p.yaml", "procedure: p\nsteps:\n  - position: {attitude: {up: +z}}\n  - rate: {about: +x, rate: 10 deg/s, record: 1 s}\n")
    plan = compile_plan(load_procedure(proc), st)
    assert len(plan.violations) == 1 and "no table axis is aligned with IMU axis +x" in plan.violations[0]


def test_turn_is_honoured_on_a_three_axis_table(write, station):
    proc = write("p.yaml", "procedure: p\nsteps:\n  - position: {attitude: {up: +z, turn: 30 deg}}\n")
    step = compile_plan(load_procedure(proc), station).steps[0]
    r = body_to_base(station, step.targets)
    assert np.allclose(r.apply([1, 0, 0]), [math.cos(math.radians(30)), math.sin(math.radians(30)), 0], atol=1e-12)


def test_estimated_duration_adds_up(station):
    plan = compile_plan(load_procedure(PROCEDURES / "multiposition.yaml"), station)
    for a, b in zip(plan.steps, plan.steps[1:]):
        assert b.estimated_start == pytest.approx(a.estimated_start + a.estimated_duration)
    assert plan.estimated_duration == pytest.approx(sum(s.estimated_duration for s in plan.steps))
    assert all(s.estimated_duration > s.record + s.settle_time for s in plan.steps[1:])


# -- settle timeouts and the procedure's duration --------------------------------------------------


def test_a_settle_timeout_that_cannot_be_met_is_a_violation(write, station):
    proc = write("p.yaml", """
        procedure: p
        steps:
          - position: {angles: {outer: 0 deg}, settle: {time: 10 s, timeout: 5 s}}
          - position: {angles: {outer: 180 deg}, settle: {time: 1 s, timeout: 2 s}}
          - position: {angles: {outer: 0 deg}, settle: {time: 1 s, timeout: 2.6 s}}
          - rate: {axis: outer, rate: 300 deg/s, acceleration: 10 deg/s^2, settle: {time: 1 s, timeout: 20 s}}
          - position: {angles: {outer: 0 deg}}
          - position: {angles: {outer: 180 deg}, settle: {time: 1 s, timeout: 60 s}}
    """)
    plan = compile_plan(load_procedure(proc), station)
    text = "\n".join(plan.violations)
    assert len(plan.violations) == 3, text
    assert "step 0 (position outer 0 deg): settle timeout 5 s is shorter than the settle time 10 s" in text
    # 180 deg at 300 deg/s^2 and 500 deg/s takes 1.55 s at best: with the 1 s settle time, 2 s cannot do
    assert "step 1 (position outer 180 deg): settle timeout 2 s is shorter than the motion at the axis limits (1.5 s)" in text
    assert "step 3 (rate 300 deg/s about outer): settle timeout 20 s is shorter than the motion at the axis limits (30.0 s)" in text
    # 2.6 s beats the ideal move and settle time (2.55 s) but not the estimate with the servo's ringing (2.64 s): a warning
    assert len(plan.warnings) == 1 and "step 2 " in plan.warnings[0] and "will probably time out" in plan.warnings[0]
    assert all(re.match(r".*p\.yaml:\d+: step \d ", v) for v in plan.violations + plan.warnings)


def test_the_estimated_duration_is_bounded(write, station):
    body = "steps:\n  - repeat: {count: 8, steps: [{wait: 23 h}]}\n"
    plan = compile_plan(load_procedure(write("p.yaml", "procedure: p\n" + body)), station)
    assert len(plan.violations) == 1 and "estimated duration 184.0 h is longer than bounds.max_duration = 168 h" in plan.violations[0]
    raised = compile_plan(load_procedure(write("q.yaml", "procedure: q\nbounds: {max_duration: 8 d}\n" + body)), station)
    assert raised.ok


# -- non-default tables ------------------------------------------------------------------------------

TURN_TILT = """
    - {name: turn, axis: +z, range: continuous, rate_limit: 1000 deg/s, acceleration_limit: 500 deg/s^2}
    - {name: tilt, axis: +x, range: [-180 deg, 180 deg], rate_limit: 100 deg/s, acceleration_limit: 100 deg/s^2}
"""
TWO_AXIS_TABLES = {
    "tilt(+x) outer, turn(+z) inner": TILT_TURN,
    "turn(+z) outer, tilt(+x) inner": TURN_TILT,
    "turn(+z) outer, tilt(+y) inner": TURN_TILT.replace("axis: +x", "axis: +y"),
    "tilt(-y) outer, turn(+z) inner": TILT_TURN.replace("axis: +x", "axis: -y"),
}


def two_axis(station_text, write, table):
    return load_station(write("station.yaml", with_axes(station_text, TWO_AXIS_TABLES[table].lstrip("\n"))))


def reachable(station, mount, up_body) -> bool:
    """Independent of the solver: which IMU directions a 2-axis chain can bring up.
    Outer axis vertical: the inner axis must be horizontal to the direction (it
    alone tilts it up); inner axis vertical at home: every direction (it turns
    the direction into the plane the outer axis tilts)."""
    outer, inner = (np.array(a.axis) for a in station.table.axes)
    if abs(outer[2]) == 1:
        return abs(np.dot(mount.apply(up_body), inner)) < 1e-9
    return True


@pytest.mark.parametrize("table", TWO_AXIS_TABLES)
@pytest.mark.parametrize("name", sorted(p.name for p in PROCEDURES.glob("*.yaml")))
def test_every_shipped_attitude_is_solved_wherever_a_two_axis_table_can_reach_it(station_text, write, table, name):
    st = two_axis(station_text, write, table)
    mount = st.imus[0].mount
    for spec in load_procedure(PROCEDURES / name).steps:
        if isinstance(spec, PromptSpec) and spec.fixture is not None:
            mount = spec.fixture[1]
        if not isinstance(spec, PositionSpec) or spec.attitude is None:
            continue
        up = spec.attitude.body_to_level().inv().apply([0.0, 0.0, 1.0])
        solved = solve_attitude(st.chain, st.table.axes, mount, spec.attitude, np.zeros(2))
        assert isinstance(solved, str) != reachable(st, mount, up), (spec.name, up, solved)
        if not isinstance(solved, str):
            assert np.allclose(up_in_body(st, solved, mount), up, atol=1e-9), spec.name


def test_the_issue_cases_on_a_turn_outer_tilt_inner_table(station_text, write):
    st = two_axis(station_text, write, "turn(+z) outer, tilt(+x) inner")
    proc = write("p.yaml", """
        procedure: p
        steps:
          - position: {attitude: {up: +z, tilt_about: +y, tilt: 0 deg}}
          - position: {attitude: {up: +z}}
          - position: {attitude: {up: +z, tilt_about: +y, tilt: 1e-9 rad}}
          - position: {attitude: {up: +z, tilt_about: +y, tilt: 0.001 deg}}
          - position: {attitude: {up: +y, tilt_about: +x, tilt: 180 deg}}
    """)
    plan = compile_plan(load_procedure(proc), st)
    assert [s.refused for s in plan.steps] == [False, False, False, True, False], plan.violations
    assert "tilted 0.001 deg about +y' is not reachable" in plan.violations[0]
    assert np.allclose(up_in_body(st, plan.steps[4].targets), [0, -1, 0], atol=1e-12)


def test_a_free_axis_stays_where_it_is_or_takes_the_turn(station_text, write):
    """A vertical outer axis sets the azimuth of any reachable attitude; an
    inner axis along the up direction only that of its own direction."""
    outer = two_axis(station_text, write, "turn(+z) outer, tilt(+x) inner")
    inner = two_axis(station_text, write, "tilt(+x) outer, turn(+z) inner")
    proc = write("p.yaml", """
        procedure: p
        steps:
          - position: {angles: {turn: 40 deg, tilt: 0 deg}}
          - position: {attitude: {up: +y}}
          - position: {attitude: {up: +z, turn: 30 deg}}
          - position: {attitude: {up: -y, turn: -60 deg}}
    """)
    for st, reached in ((outer, [True, True, True, True]), (inner, [True, True, True, False])):
        plan = compile_plan(load_procedure(proc), st)
        assert [not s.refused for s in plan.steps] == reached, plan.violations
        for step, spec in zip(plan.steps[2:], plan.procedure.steps[2:]):
            if not step.refused:
                want = spec.attitude.body_to_level(spec.attitude.turn)
                assert (want.inv() * body_to_base(st, step.targets)).magnitude() < 1e-9, step.name
    assert "'-y up, turned -60 deg' is not reachable on this 2-axis table with this turn" in plan.violations[0]
    # with the azimuth free, the vertical outer axis keeps its 40 deg
    assert math.degrees(compile_plan(load_procedure(proc), outer).steps[1].targets[0]) == pytest.approx(40)


def test_a_rate_goes_to_the_continuous_axis_when_two_are_aligned(write, station_text):
    zxz = ("    - {name: outer, axis: +z, range: [-170 deg, 170 deg], rate_limit: 100 deg/s, acceleration_limit: 100 deg/s^2}\n"
           "    - {name: middle, axis: +x, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 500 deg/s^2}\n"
           "    - {name: inner, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 500 deg/s^2}\n")
    st = load_station(write("zxz.yaml", with_axes(station_text, zxz)))
    proc = write("p.yaml", "procedure: p\nsteps:\n  - position: {attitude: {up: +z}}\n  - rate: {about: +z, rate: 50 deg/s, record: 1 s}\n")
    plan = compile_plan(load_procedure(proc), st)
    assert plan.ok, plan.violations
    assert plan.steps[1].rate_axis == "inner"


@pytest.mark.parametrize("axes", [TILT_TURN.lstrip("\n"), ONE_AXIS])
def test_bench_plan_of_the_calibration_on_other_tables_lists_the_violations(station_text, write, axes, capsys):
    from bench.cli import main

    path = write("station.yaml", with_axes(station_text, axes))
    assert main(["plan", str(PROCEDURES / "calibration.yaml"), "--station", str(path)]) == 2
    out = capsys.readouterr().out
    assert "about +x: no table axis  [refused: see the violations]" in out or "cannot turn continuously" in out
    assert "limit violation(s); this procedure will not run on this station" in out
    rate_lines = [line for line in out.splitlines() if " rate " in line and "rate 20 deg/s about +x" in line]
    assert rate_lines and all("refused" in line for line in rate_lines)
