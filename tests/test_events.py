"""The sequencer's event stream: its order, that the run file holds exactly what
was published, and that a subscriber other than the run store cannot stop a run."""

import logging

import h5py
import numpy as np
import pytest

from bench.assembly import build_station
from bench.events import (EventStream, Fault, ImuBlock, LinkStatistics, PromptAnswered, RunFinished, RunOpened, RunStarted,
                          StepFinished, StepStarted, StepTimes, TableBlock)
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.runstore import read_run_info, read_step
from bench.station import load_station
from common.clock import VirtualClock
from tests.test_run import SHORT

PROMPT = SHORT + "  - prompt: {message: turn the cube, fixture: {mount: {x: +z, y: -y, z: +x}}}\n  - wait: 0.5 s\n"


def _run(tmp_path, write, text=SHORT, subscribers=(), prepare=None):
    config = load_station()
    plan = compile_plan(load_procedure(write("p.yaml", text)), config)
    station = build_station(config, 3, VirtualClock())
    if prepare:
        prepare(station)
    events: list = []
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=3, station=station,
                       subscribers=(events.append, *subscribers))
    return plan, outcome, events


def test_the_events_of_a_run_come_in_order_and_the_file_holds_exactly_them(tmp_path, write):
    plan, outcome, events = _run(tmp_path, write, PROMPT)
    assert outcome.result.status == "complete"
    opened = events[0]
    assert isinstance(opened, RunOpened) and (opened.run_id, opened.path, opened.plan, opened.first_step) == (
        outcome.run_id, outcome.path, plan, 0)
    assert opened.attrs["status"] == "running" and opened.attrs["steps_planned"] == len(plan.steps)
    assert isinstance(events[1], RunStarted) and events[1].first_step == 0
    (answered,) = [e for e in events if isinstance(e, PromptAnswered)]
    assert answered.by.startswith("answered automatically") and answered.utc.endswith("Z")
    prompt = next(s for s in read_run_info(outcome.path).steps if s.kind == "prompt")
    with h5py.File(outcome.path) as f:
        stored = f["steps"][f"{prompt.index:04d}"].attrs
        assert (stored["answered_by"], stored["answered_utc"]) == (answered.by, answered.utc)
    assert isinstance(events[-1], RunFinished) and events[-1].status == "complete" and events[-1].table_stopped
    assert not any(isinstance(e, Fault) for e in events)
    # per step: started, its measurement window, data, counters, finished; nothing outside a step but the ends
    starts = [i for i, e in enumerate(events) if isinstance(e, StepStarted)]
    ends = [i for i, e in enumerate(events) if isinstance(e, StepFinished)]
    assert [events[i].step.index for i in starts] == [e.index for e in (events[i] for i in ends)] == list(range(len(plan.steps)))
    assert all(a < b for a, b in zip(ends, starts[1:])) and all(s < e for s, e in zip(starts, ends))
    info = read_run_info(outcome.path)
    for k, (s, e) in enumerate(zip(starts, ends)):
        inside = events[s + 1:e]
        times = [x for x in inside if isinstance(x, StepTimes)]
        assert len(times) == 1 and isinstance(inside[-1], LinkStatistics) and events[e].status == "complete"
        assert (times[0].settled_at is None) == (plan.steps[k].kind in ("wait", "prompt"))
        stored = info.steps[k]
        assert (stored.record_start, stored.record_end, stored.t_start, stored.t_end) == (
            times[0].record_start, times[0].record_end, events[s].t, events[e].t)
        imu, table = read_step(outcome.path, k)
        published = [x.samples for x in inside if isinstance(x, ImuBlock) and x.imu == "imu1"]
        assert np.array_equal(imu["imu1"]["counter"], _joined([p.counter for p in published]))
        assert np.array_equal(imu["imu1"]["gyro"], _joined([p.gyro for p in published]).reshape(-1, 3))
        states = [x.states for x in inside if isinstance(x, TableBlock)]
        assert np.array_equal(table["angle"], _joined([st.angle for st in states]).reshape(table["angle"].shape))
        assert len(published) > 0 or plan.steps[k].record == 0
    # the prompt's fixture change is in the mounts of the steps after it
    prompt = next(i for i in starts if events[i].step.kind == "prompt")
    after = next(i for i in starts if i > prompt)
    assert not np.allclose(events[after].mounts["imu1"], events[starts[0]].mounts["imu1"])


def _joined(arrays):
    return np.concatenate(arrays) if arrays else np.empty(0)


def test_a_failing_subscriber_is_dropped_and_the_run_goes_on(tmp_path, write, caplog):
    calls = []

    def broken(event):
        calls.append(event)
        if isinstance(event, TableBlock):
            raise ConnectionError("database down")

    with caplog.at_level(logging.ERROR, logger="bench"):
        plan, outcome, events = _run(tmp_path, write, subscribers=(broken,))
    assert outcome.result.status == "complete" and read_run_info(outcome.path).status == "complete"
    assert isinstance(calls[-1], TableBlock) and len(calls) < len(events)  # dropped at its first failure
    assert "no longer follows the run: database down" in caplog.text


def test_a_fault_is_published_before_the_run_finishes_and_the_step_ends_incomplete(tmp_path, write):
    def prepare(station):
        original = station.imus["imu1"].read

        def read():
            if station.clock.now() > 6.0:
                raise OSError("link lost")
            return original()

        station.imus["imu1"].read = read

    plan, outcome, events = _run(tmp_path, write, prepare=prepare)
    assert outcome.result.status == "aborted"
    fault = next(e for e in events if isinstance(e, Fault))
    assert "link lost" in fault.reason and fault.stopped_by == "fault"
    finished = [e for e in events if isinstance(e, StepFinished)]
    assert finished[-1].status == "incomplete" and events.index(fault) < events.index(finished[-1])
    assert isinstance(events[-1], RunFinished) and events[-1].reason == fault.reason
    assert read_run_info(outcome.path).steps[-1].status == "incomplete"


def test_event_stream_raises_for_a_critical_subscriber_only():
    stream = EventStream(critical=(lambda e: (_ for _ in ()).throw(OSError("disk")),))
    with pytest.raises(OSError, match="disk"):
        stream.publish(RunStarted(0.0, 0))
    quiet = EventStream(others=(lambda e: 1 / 0,))
    quiet.publish(RunStarted(0.0, 0))
    assert quiet.others == []


def test_a_resumed_simulation_publishes_the_stored_steps_as_stored_and_keeps_the_file_s(tmp_path, write):
    from bench.resume import resume_point
    from tests.test_resume import aborted_run

    outcome = aborted_run(write("p.yaml", SHORT), tmp_path / "runs")
    before = {s.index: read_step(outcome.path, s.index)[0]["imu1"]["counter"]
              for s in read_run_info(outcome.path).steps if s.status == "complete"}
    point = resume_point(outcome.path)
    events: list = []
    again = run_plan(point.plan, None, AutoOperator(), resume=point, subscribers=(events.append,))
    assert again.result.status == "complete" and events[0].first_step == point.first_step == len(before)
    started = [e for e in events if isinstance(e, StepStarted)]
    assert [e.stored for e in started] == [e.step.index < point.first_step for e in started]
    assert len(started) == len(point.plan.steps)  # a simulation re-runs the stored steps to get where it was
    for index, counters in before.items():
        assert np.array_equal(read_step(outcome.path, index)[0]["imu1"]["counter"], counters)
    assert read_run_info(outcome.path).status == "complete"
