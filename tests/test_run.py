"""Running plans on the simulated bench: data, settling, faults, interruption, several IMUs."""

import json
import math

import h5py
import numpy as np
import pytest

from bench.assembly import build_station
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.runstore import read_run_info, read_step
from bench.station import load_station
from common.clock import VirtualClock
from common.errors import DeviceError
from tests.conftest import ONE_AXIS, PROCEDURES, with_axes

SHORT = """
procedure: short
defaults:
  position: {settle: {tolerance: 0.01 deg, time: 0.5 s}, record: 2 s}
  rate: {settle: {tolerance: 0.05 deg/s, time: 0.5 s}, record: 2 s, whole_revolutions: true, acceleration: 200 deg/s^2}
steps:
  - position: {attitude: {up: +x}}
  - rate: {about: +x, rate: 90 deg/s}
  - rate: {about: +x, rate: -180 deg/s}
  - position: {attitude: {up: +z, tilt_about: +y, tilt: 45 deg}}
  - wait: 1 s
  - position: {angles: {outer: 10 deg, middle: 20 deg, inner: -30 deg}}
"""


def run(procedure_path, tmp_path, station_config=None, seed=1, prepare=None):
    config = station_config or load_station()
    plan = compile_plan(load_procedure(procedure_path), config)
    station = build_station(config, seed, VirtualClock())
    if prepare:
        prepare(station)
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=seed, station=station)
    return outcome, station, plan


def all_counters(path, imu="imu1"):
    info = read_run_info(path)
    return np.concatenate([read_step(path, s.index)[0][imu]["counter"] for s in info.steps])


def test_multiposition_run_stores_every_sample_of_27_steps(tmp_path):
    outcome, station, plan = run(PROCEDURES / "multiposition.yaml", tmp_path)
    assert outcome.result.status == "complete" and outcome.result.table_stopped
    info = read_run_info(outcome.path)
    assert info.status == "complete" and len(info.steps) == 27
    assert all(s.status == "complete" for s in info.steps)
    counters = all_counters(outcome.path)
    assert np.array_equal(counters, np.arange(len(counters)))  # no sample lost or repeated between steps
    for s in info.steps:
        imu, table = read_step(outcome.path, s.index)
        t = imu["imu1"]["time"]
        assert s.t_start <= t[0] and s.record_end <= t[-1] + 1e-9
        window = (t >= s.record_start) & (t <= s.record_end)
        assert abs(window.sum() - 10_000) <= 1
        # in the record window the table holds the target within tolerance and does not move
        tw = (table["time"] >= s.record_start) & (table["time"] <= s.record_end)
        target = np.array(list(s.command["targets_rad"].values()))
        err = (table["angle"][tw] - target + math.pi) % (2 * math.pi) - math.pi
        assert np.abs(err).max() <= math.radians(0.01)
    assert np.all(np.abs(station.world.axis_motion(np.array([station.clock.now()]))[1]) < 1e-9)


def test_rate_steps_record_whole_revolutions_at_rate(write, tmp_path):
    outcome, station, plan = run(write("short.yaml", SHORT), tmp_path)
    assert outcome.result.status == "complete"
    info = read_run_info(outcome.path)
    for s in info.steps:
        if s.kind != "rate":
            continue
        _, table = read_step(outcome.path, s.index)
        axis = station.config.table.axis_names.index(s.command["axis"])
        tw = (table["time"] >= s.record_start) & (table["time"] <= s.record_end)
        assert np.allclose(table["rate"][tw, axis], s.command["rate_rad_s"], atol=math.radians(0.05))
        turns = (s.record_end - s.record_start) * abs(s.command["rate_rad_s"]) / (2 * math.pi)
        assert turns == pytest.approx(round(turns), abs=1e-9) and turns >= 1 - 1e-9


def test_same_seed_same_data_other_seed_other_noise(write, tmp_path):
    proc = write("short.yaml", SHORT)
    a = run(proc, tmp_path / "a", seed=3)[0]
    b = run(proc, tmp_path / "b", seed=3)[0]
    c = run(proc, tmp_path / "c", seed=4)[0]
    da, db, dc = (read_step(o.path, 3)[0]["imu1"]["gyro"] for o in (a, b, c))
    assert np.array_equal(da, db)
    assert not np.array_equal(da, dc)


def interrupt_on_read(station, calls, exc):
    imu = station.imus["imu1"]
    original = imu.read
    count = {"n": 0}

    def read():
        count["n"] += 1
        if count["n"] == calls:
            raise exc
        return original()

    imu.read = read


@pytest.mark.parametrize("exc, reason", [(KeyboardInterrupt(), "Ctrl-C"), (DeviceError("serial port vanished"), "serial port vanished"),
                                         (RuntimeError("bug"), "unexpected RuntimeError")])
def test_interrupted_run_leaves_table_stopped_and_file_readable(write, tmp_path, exc, reason):
    outcome, station, plan = run(write("short.yaml", SHORT), tmp_path, prepare=lambda st: interrupt_on_read(st, 14, exc))
    result = outcome.result
    assert result.status == "aborted" and reason in result.reason and result.table_stopped
    assert 0 < result.steps_completed < len(plan.steps)
    info = read_run_info(outcome.path)
    assert info.status == "aborted" and reason in info.attrs["abort_reason"] and info.attrs["table_stopped"]
    done = [s for s in info.steps if s.status == "complete"]
    assert len(done) == result.steps_completed == info.attrs["steps_completed"]
    assert info.steps[-1].status == "incomplete"
    counters = all_counters(outcome.path)
    assert np.array_equal(counters, np.arange(len(counters)))
    assert station.table.commands[-1][1] == "stop"
    assert np.all(np.abs(station.world.axis_motion(np.array([station.clock.now()]))[1]) < math.radians(1e-3))


def test_table_fault_aborts_and_still_stops(write, tmp_path):
    def prepare(st):
        original = st.table.read_states
        count = {"n": 0}

        def read_states():
            count["n"] += 1
            if count["n"] == 10:
                st.table.inject_fault("middle")
            return original()

        st.table.read_states = read_states

    outcome, station, _ = run(write("short.yaml", SHORT), tmp_path, prepare=prepare)
    assert outcome.result.status == "aborted" and "table axis middle reports" in outcome.result.reason
    assert "FAULT" in outcome.result.reason and station.table.commands[-1][1] == "stop"


def test_silent_imu_aborts_the_run(write, tmp_path):
    def prepare(st):
        original = st.imus["imu1"].read
        from drivers.imu.protocol import ImuSamples

        def read():
            samples = original()
            return samples if st.clock.now() < 5.0 else ImuSamples.empty()

        st.imus["imu1"].read = read

    outcome, _, _ = run(write("short.yaml", SHORT), tmp_path, prepare=prepare)
    assert outcome.result.status == "aborted" and "has sent no sample" in outcome.result.reason


def test_a_stalled_table_times_out(write, tmp_path):
    proc = write("p.yaml", "procedure: p\nsteps:\n  - position:\n      angles: {outer: 90 deg}\n"
                           "      settle: {tolerance: 0.01 deg, time: 1 s, timeout: 5 s}\n")

    def stall(st):
        st.table.move_to = lambda targets: None

    outcome, station, _ = run(proc, tmp_path, prepare=stall)
    assert outcome.result.status == "aborted" and "StepTimeout" in outcome.result.reason and "did not settle" in outcome.result.reason


TWO_IMUS = """
  - name: imu2
    serial: SIM-0002
    backend: simulated
    sample_rate: 500 Hz
    mount: {x: +y, y: -x, z: +z}
    simulation:
      accelerometer: {bias: 10 mg, noise_density: 0.0001 g/sqrt(Hz)}
      gyroscope: {bias: 0.1 deg/s, scale_factor: 1000 ppm, noise_density: 0.001 deg/s/sqrt(Hz)}
"""


def test_several_imus_each_with_their_own_parameters(write, tmp_path, station_text):
    config = load_station(write("two.yaml", station_text + TWO_IMUS))
    outcome, station, _ = run(write("short.yaml", SHORT), tmp_path, station_config=config)
    assert outcome.result.status == "complete"
    info = read_run_info(outcome.path)
    assert json.loads(info.attrs["dut_serials"]) == {"imu1": "SIM-0001", "imu2": "SIM-0002"}
    imus, _ = read_step(outcome.path, 5)
    s = info.steps[5]
    for name, rate in (("imu1", 1000), ("imu2", 500)):
        t = imus[name]["time"]
        assert abs(((t >= s.record_start) & (t <= s.record_end)).sum() - 2 * rate) <= 1
    # same table, different mounts: imu2's x is imu1's y, its y imu1's -x (up to each unit's errors)
    w = (imus["imu2"]["time"] >= s.record_start) & (imus["imu2"]["time"] <= s.record_end)
    f2 = imus["imu2"]["accel"][w].mean(axis=0) - 10e-3 * 9.80665
    w1 = (imus["imu1"]["time"] >= s.record_start) & (imus["imu1"]["time"] <= s.record_end)
    from analysis.error_model import compensate

    _, f1 = compensate(station.imus["imu1"].model, imus["imu1"]["gyro"][w1], imus["imu1"]["accel"][w1])
    f1 = f1.mean(axis=0)
    assert np.allclose(f2, [f1[1], -f1[0], f1[2]], atol=0.015)  # imu1 bias instability is 0.5 mg
    assert all_counters(outcome.path, "imu2").tolist() == list(range(len(all_counters(outcome.path, "imu2"))))


def test_fixture_change_on_a_single_axis_table(write, tmp_path, station_text):
    config = load_station(write("one.yaml", with_axes(station_text, ONE_AXIS)))
    proc = write("fx.yaml", """
        procedure: fixture
        steps:
          - position: {attitude: {up: +z}, record: 1 s}
          - prompt: {message: "Turn the IMU onto its side, x up", fixture: {mount: {x: +z, y: +x, z: +y}}}
          - position: {attitude: {up: +x}, record: 1 s}
          - rate: {about: +x, rate: 90 deg/s, revolutions: 1}
    """)
    outcome, station, _ = run(proc, tmp_path, station_config=config)
    assert outcome.result.status == "complete"
    with h5py.File(outcome.path) as f:
        assert np.allclose(f["steps/0000/imu/imu1"].attrs["mount"], np.eye(3))
        assert np.allclose(f["steps/0002/imu/imu1"].attrs["mount"], [[0, 1, 0], [0, 0, 1], [1, 0, 0]])
    imus, _ = read_step(outcome.path, 2)
    s = read_run_info(outcome.path).steps[2]
    t = imus["imu1"]["time"]
    w = (t >= s.record_start) & (t <= s.record_end)
    from analysis.error_model import compensate

    _, force = compensate(station.imus["imu1"].model, imus["imu1"]["gyro"][w], imus["imu1"]["accel"][w])
    assert np.allclose(force.mean(axis=0), [9.7987, 0, 0], atol=0.01)  # x now senses gravity


def test_stop_request_stops_at_the_next_tick_and_never_cuts_teardown_short(write, tmp_path):
    import signal

    from bench.sequencer import StopRequest

    stop = StopRequest()
    stop(signal.SIGTERM, None)
    assert stop.reason == "stopped by signal SIGTERM"
    with pytest.raises(KeyboardInterrupt):
        stop(signal.SIGINT, None)
    blocking = StopRequest()
    blocking.blocking = True  # during an operator prompt
    with pytest.raises(KeyboardInterrupt):
        blocking(signal.SIGINT, None)

    def prepare(st):
        original = st.imus["imu1"].read

        def read():
            if st.clock.now() > 8.0:  # the operator keeps pressing Ctrl-C, even while the table stops
                st.stop_request(signal.SIGINT, None)
            return original()

        st.imus["imu1"].read = read

    config = load_station()
    plan = compile_plan(load_procedure(write("short.yaml", SHORT)), config)
    station = build_station(config, 1, VirtualClock())
    request = StopRequest()
    station.stop_request = request
    prepare(station)
    from bench.events import EventStream
    from bench.runstore import RunMeta, RunRecorder, RunWriter
    from bench.sequencer import Sequencer

    writer = RunWriter(tmp_path / "r.h5", plan, RunMeta("r", "sim", "0"))
    result = Sequencer(plan, station, AutoOperator(), EventStream((RunRecorder(writer),)), stop=request).run()
    assert result.status == "aborted" and result.reason == "interrupted by the operator (Ctrl-C)" and result.table_stopped
    assert read_run_info(tmp_path / "r.h5").steps[-1].t_end < 10.0
