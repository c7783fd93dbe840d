"""Compiling procedures against stations: attitudes, limits, reachability, durations."""

import math
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.plan import compile_plan
from bench.procedure import load_procedure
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
