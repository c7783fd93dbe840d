"""Run files: the only module that knows HDF5.

A run file holds one execution of a plan: the procedure and station text, the
expanded plan, the station geometry, and one group per executed step with every
IMU's samples and the table state. It is written step by step and flushed as it
goes; the layout is documented in ``docs/run-format.md`` and is a contract.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import logging
import math
import os
import signal
import threading
import time
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import h5py
import numpy as np

from analysis.earth import earth_rate_enu, normal_gravity
from bench.events import (ChamberBlock, Event, ImuBlock, LinkStatistics, PromptAnswered, RunFinished, RunStarted,
                          StepFinished, StepStarted, StepTimes, TableBlock)
from bench.plan import Plan, PlanStep
from common.clock import utc_now
from common.diskspace import Reserve, available_bytes, megabytes, write_problem
from common.errors import RunFileError, RunWriteError
from common.files import ensure_folder, fsync_directory, write_bytes_atomic
from drivers.imu.protocol import ImuSamples
from drivers.table.protocol import TableStates
from reports.run_results import RESULT_DOCUMENTS, RunResults, analyses_digest

FORMAT = "bench-run"
FORMAT_VERSION = 2  # the newest this software reads; a table run is written as 1, an imported recording as 2
TABLE_RUN_VERSION = 1
STATUSES = ("running", "complete", "aborted", "failed")
LIVE_RETRY_S = 3.0  # how long a reader retries a live run file caught mid-write
# Buffered samples are written and flushed once they hold FLUSH_SECONDS of data and as long has passed on
# the wall clock since the last flush: at real time every 5 s, as ever; a virtual clock, which runs hundreds
# of times faster, flushes every 5 s of wall time, or BUFFERED_SECONDS of data, whichever comes first.
FLUSH_SECONDS = 5.0
BUFFERED_SECONDS = 60.0
# Samples go to disk as they are written, not held in HDF5's chunk cache until the flush: a flush then
# writes metadata only, which keeps short the moment in which a kill finds the file half updated.
NO_CHUNK_CACHE = 0
# New metadata (a step's groups, datasets and attributes) is carved from blocks of this size. A kill
# between HDF5 writing an object's metadata and the superblock that moves the end of the file past its
# block leaves a file that does not open ("addr overflow"): with HDF5's 2 KiB blocks nearly every
# step's flush had that moment, with 1 MiB blocks a run has a few (a calibration's metadata is ~2 MiB).
META_BLOCK = 1 << 20
log = logging.getLogger("bench")
_STR = h5py.string_dtype()


def new_run_id() -> str:
    """Sortable and unique: UTC time of creation plus a random suffix."""
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ") + "-" + uuid.uuid4().hex[:8]


@dataclass(frozen=True)
class RunMeta:
    run_id: str
    mode: str  # sim | hardware | replay
    software_version: str
    operator: str = ""
    seed: int | None = None


def _absolute(path: str) -> Path:
    """A procedure file's absolute path, its folder resolved as the procedure
    loader resolves includes (from the folder the file was named in, so a
    symlinked file keeps its name and its includes their places)."""
    p = Path(path)
    return p.parent.resolve() / p.name


TABLE_CHUNK_ROWS, IMU_CHUNK_ROWS = 1024, 8192
IMU_COLUMNS = {"time": ((), np.float64, "s"), "counter": ((), np.int64, "1"), "gyro": ((3,), np.float64, "rad/s"),
               "accel": ((3,), np.float64, "m/s^2"), "temperature": ((), np.float32, "degC"),
               "status": ((), np.uint16, "device status bits, 0 = ok")}
METADATA_ROOM = 256 * 1024  # bytes a flush may add besides the samples (object headers, B-tree nodes)


CHAMBER_COLUMNS = {"time": ((), np.float64, "s"), "air": ((), np.float64, "degC"), "setpoint": ((), np.float64, "degC"),
                   "working_setpoint": ((), np.float64, "degC"), "alarms": ((), np.uint16, "ChamberAlarm bits")}
CHAMBER_CHUNK_ROWS = 256


def _table_columns(n_axes: int) -> dict[str, tuple[tuple[int, ...], type, str]]:
    return {"time": ((), np.float64, "s"), "angle": ((n_axes,), np.float64, "rad"),
            "rate": ((n_axes,), np.float64, "rad/s"), "flags": ((n_axes,), np.uint16, "AxisFlag bits")}


def _row_bytes(columns: dict[str, tuple[tuple[int, ...], type, str]]) -> int:
    return sum(np.dtype(dtype).itemsize * math.prod(shape) for shape, dtype, _ in columns.values())


class _Series:
    """Buffered appends to a group of resizable datasets sharing their first axis."""

    def __init__(self, group: h5py.Group, columns: dict[str, tuple[tuple[int, ...], np.dtype, str]], chunk_rows: int):
        self.group = group
        self.datasets: dict[str, h5py.Dataset] = {}
        for name, (shape, dtype, unit) in columns.items():
            ds = group.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=(chunk_rows, *shape))
            ds.attrs["unit"] = unit
            self.datasets[name] = ds
        self.buffers: dict[str, list[np.ndarray]] = {name: [] for name in columns}
        self.chunk_rows = chunk_rows
        self.row_bytes = _row_bytes(columns)
        self.pending = 0
        self.rows = 0

    def add(self, **arrays: np.ndarray) -> None:
        for name, array in arrays.items():
            self.buffers[name].append(array)
        self.pending += len(next(iter(arrays.values())))

    def growth(self) -> int:
        """Bytes the pending rows add to the file: whole chunks, as HDF5 allocates them."""
        chunks = -(-(self.rows + self.pending) // self.chunk_rows) + (self.rows // -self.chunk_rows)
        return chunks * self.chunk_rows * self.row_bytes

    def write(self, whole_chunks: bool = False) -> None:
        """Append the pending rows; with ``whole_chunks`` only up to the last
        chunk they fill, the rest kept for the next write (a chunk written
        whole is written once, not read back and written again)."""
        end = self.rows + self.pending
        if whole_chunks:
            end -= end % self.chunk_rows
        count = end - self.rows
        if count <= 0:
            return
        for name, parts in self.buffers.items():
            parts[:] = [np.concatenate(parts)]
            ds = self.datasets[name]
            ds.resize(end, axis=0)
            ds[self.rows :] = parts[0][:count]
        # the buffers are let go only once every column holds them: a failed write is repeated whole
        for parts in self.buffers.values():
            parts[:] = [parts[0][count:]] if count < len(parts[0]) else []
        self.rows, self.pending = end, self.pending - count


class StepWriter:
    """Writes one step's group; data are buffered and written every
    ``FLUSH_SECONDS`` of samples (and of wall-clock time; see there) and when
    the step ends. Once the run file has
    failed a write, new samples are not kept (the run is stopping)."""

    def __init__(self, run: "RunWriter", step: PlanStep, mounts: dict[str, np.ndarray]):
        self.run = run
        self.index = step.index
        self.group = run.file["steps"].create_group(f"{step.index:04d}")
        g = self.group
        g.attrs.update(
            index=step.index, kind=step.kind, name=step.name, tags=json.dumps(list(step.tags)), source=step.source,
            command=step.command_json(run.axis_names), status="running", t_start=math.nan, t_end=math.nan,
            record_start=math.nan, record_end=math.nan, estimated_duration=step.estimated_duration,
        )
        self.table = _Series(g.create_group("table"), _table_columns(len(run.axis_names)), chunk_rows=TABLE_CHUNK_ROWS)
        # a station with a chamber keeps its readings in every step (the air through every position)
        self.chamber = (_Series(g.create_group("chamber"), CHAMBER_COLUMNS, chunk_rows=CHAMBER_CHUNK_ROWS)
                        if run.has_chamber else None)
        self.imus: dict[str, _Series] = {}
        for name, rate in run.imu_rates.items():
            ig = g.require_group("imu").create_group(name)
            self.imus[name] = _Series(ig, IMU_COLUMNS, chunk_rows=IMU_CHUNK_ROWS)
            ig.attrs.update(sample_rate_hz=rate, mount=mounts[name])
        self._flush_rows = {name: int(FLUSH_SECONDS * rate) for name, rate in run.imu_rates.items()}
        self._most_rows = {name: int(BUFFERED_SECONDS * rate) for name, rate in run.imu_rates.items()}
        self._flushed = time.monotonic()
        run.store()

    def set(self, **attrs) -> None:
        self.group.attrs.update(attrs)

    def add_table(self, states: TableStates) -> None:
        if len(states) and self.run.failure is None:
            self.table.add(time=states.time, angle=states.angle, rate=states.rate, flags=states.flags)

    def add_chamber(self, states) -> None:
        if states and self.chamber is not None and self.run.failure is None:
            self.chamber.add(time=np.array([s.time for s in states]), air=np.array([s.air for s in states]),
                             setpoint=np.array([s.setpoint for s in states]),
                             working_setpoint=np.array([s.working_setpoint for s in states]),
                             alarms=np.array([int(s.alarms) for s in states], np.uint16))

    def add_imu(self, name: str, samples: ImuSamples) -> None:
        if len(samples) and self.run.failure is None:
            self.imus[name].add(
                time=samples.time, counter=samples.counter, gyro=samples.gyro, accel=samples.accel,
                temperature=samples.temperature.astype(np.float32), status=samples.status,
            )
            pending = self.imus[name].pending
            if pending >= self._flush_rows[name] and (
                    pending >= self._most_rows[name] or time.monotonic() - self._flushed >= FLUSH_SECONDS):
                self.flush(whole_chunks=True)

    def flush(self, whole_chunks: bool = False) -> None:
        series = [self.table, *self.imus.values(), *([self.chamber] if self.chamber is not None else [])]
        self.run.store(lambda: [s.write(whole_chunks) for s in series], growth=sum(s.growth() for s in series),
                       what=f"the next samples of step {self.index}")
        self._flushed = time.monotonic()

    def finish(self, status: str, **attrs) -> None:
        """Write what is buffered, then mark the step (``complete`` last, so a
        step that says complete holds all its data)."""
        self.flush()

        def mark() -> None:
            for name, series in self.imus.items():
                self.group["imu"][name].attrs["n_samples"] = series.rows
            self.group["table"].attrs["n_samples"] = self.table.rows
            if self.chamber is not None:
                self.group["chamber"].attrs["n_samples"] = self.chamber.rows
            self.group.attrs.update(attrs)
            self.group.attrs["status"] = status

        self.run.store(mark)


class RunWriter:
    """Creates a run file and fills it as the run goes (or, with :meth:`resume`,
    continues an interrupted one).

    Every write goes through :meth:`store`. A block of samples that would not
    fit on the disk is not written: the run stops with ``disk full: ...``
    (:class:`RunWriteError`), the reserve kept beside the run file is let go,
    and the samples already buffered and the step's and run's status are
    written into its room. A write that fails anyway is retried once in that
    room (HDF5 recovers from a failed flush only so); if that fails too the
    file is left as it is, ``broken``, and no more HDF5 calls are made on it.
    """

    first_step = 0  # steps before this one are in the file already (a resumed run)
    _link_before: dict[str, dict[str, int]] = {}  # link counters of the earlier sessions of a resumed run
    failure: RunWriteError | None = None  # the first write that failed or would not fit
    broken = False  # the file could not be brought to a consistent state

    def __init__(self, path: str | Path, plan: Plan, meta: RunMeta, attrs: dict | None = None):
        """``attrs`` are added to the file's root attributes (a replay's source)."""
        self.path = Path(path)
        ensure_folder(self.path.parent)
        station = plan.station
        self._devices(plan)
        if self.path.exists():
            raise FileExistsError(f"{self.path}: a run file is never written over")
        self._make_reserve("start a run")
        # made under a hidden name and renamed once its metadata is on disk: a kill during
        # creation leaves a stray '.NAME.partial', never a run file that does not open
        partial = self.path.with_name(f".{self.path.name}.partial")
        try:
            self.file = _writable(partial, "w")
        except BaseException:
            self.reserve.release()
            raise
        f = self.file
        f.attrs.update(
            format=FORMAT, format_version=TABLE_RUN_VERSION, run_id=meta.run_id, status="running", mode=meta.mode,
            created_utc=utc_now(), started_utc="", ended_utc="", software_version=meta.software_version,
            procedure_name=plan.procedure.name, procedure_path=plan.procedure.path, procedure_sha256=plan.procedure.sha256,
            station_name=station.name, station_path=station.path, station_sha256=station.sha256, operator=meta.operator,
            seed=-1 if meta.seed is None else meta.seed, abort_reason="", steps_planned=len(plan.steps), steps_completed=0,
            estimated_duration_s=plan.estimated_duration, dut_serials=json.dumps({i.name: i.serial for i in station.imus}),
        )
        if plan.procedure.temperature_order is not None:  # the procedure's order for a calibration over temperature
            f.attrs["calibration_temperature_order"] = plan.procedure.temperature_order
        f.attrs.update(attrs or {})
        src = f.create_group("source")
        src.create_dataset("procedure", data=plan.procedure.text, dtype=_STR)
        src.create_dataset("station", data=station.text, dtype=_STR)
        files = src.create_group("procedure_files")
        paths = [_absolute(sf.path) for sf in plan.procedure.files]
        for i, (sf, path) in enumerate(zip(plan.procedure.files, paths)):
            ds = files.create_dataset(f"{i:03d}", data=sf.text, dtype=_STR)
            # every path absolute, and relative to the procedure's folder: a replay
            # rebuilds the files' layout from them wherever the run was started from
            ds.attrs.update(path=str(path), relative_path=Path(os.path.relpath(path, paths[0].parent)).as_posix(),
                            sha256=sf.sha256)
        f.create_dataset("plan", data=json.dumps([plan_entry(s, self.axis_names) for s in plan.steps]), dtype=_STR)
        site = f.create_group("site")
        site.attrs.update(latitude_rad=station.site.latitude, height_m=station.site.height, heading_rad=station.site.heading,
                          gravity_m_s2=station.site.gravity, earth_rate_enu_rad_s=station.site.earth_rate_enu)
        table = f.create_group("table")
        t = station.table
        table.attrs.update(
            backend=t.backend, model=t.model, axis_names=list(t.axis_names), axis_vectors=np.array([a.axis for a in t.axes]),
            ranges_rad=json.dumps([a.range for a in t.axes]), rate_limits_rad_s=[a.rate_limit for a in t.axes],
            acceleration_limits_rad_s2=[a.acceleration_limit for a in t.axes], state_rate_hz=t.state_rate_hz,
        )
        imus = f.create_group("imus")
        for imu in station.imus:
            g = imus.create_group(imu.name)
            g.attrs.update(serial=imu.serial, backend=imu.backend, model=imu.model, sample_rate_hz=imu.sample_rate_hz,
                           mount=imu.mount.as_matrix(), lever_arm_m=imu.lever_arm)
            if imu.truth is not None:
                _write_truth(g.create_group("truth"), imu.truth, imu.temperature, imu.temperature_noise)
        f.create_group("steps")
        self.completed = 0
        try:
            self.durable()
        except RunWriteError:  # not even the metadata fitted: there is no run to keep
            self.finish("aborted", str(self.failure))
            partial.unlink(missing_ok=True)
            raise
        os.rename(partial, self.path)
        fsync_directory(self.path.parent)

    def root_attrs(self) -> dict:
        """The file's root attributes as they are now, plain values."""
        return {k: _plain(v) for k, v in self.file.attrs.items()}

    def _devices(self, plan: Plan) -> None:
        self.axis_names = plan.station.table.axis_names
        self.imu_rates = {imu.name: imu.sample_rate_hz for imu in plan.station.imus}
        self.has_chamber = plan.station.chamber is not None

    def _reserve_path(self) -> Path:
        return self.path.with_name(f".{self.path.name}.reserve")

    def _make_reserve(self, doing: str) -> None:
        """Hold the reserve, and refuse to start while the disk has no more room than it."""
        size = self._reserve_size()
        self.reserve = Reserve(self._reserve_path(), size, doing)
        room, bound = available_bytes(self.path, keep=size)
        if room < size:
            self.reserve.release()
            raise RunWriteError(f"disk full: {megabytes(room)} {bound}; to {doing} the bench needs at least "
                                f"{megabytes(2 * size)}")

    def _reserve_size(self) -> int:
        """Room for the last writes: two chunks of every series (the samples
        buffered when the run stops may straddle a chunk boundary), and metadata."""
        table = TABLE_CHUNK_ROWS * _row_bytes(_table_columns(len(self.axis_names)))
        return 2 * (table + len(self.imu_rates) * IMU_CHUNK_ROWS * _row_bytes(IMU_COLUMNS)) + 4 * METADATA_ROOM

    @classmethod
    def resume(cls, path: str | Path, plan: Plan, first_step: int, software_version: str) -> "RunWriter":
        """Reopen an interrupted run to continue it at ``first_step``. Groups of
        that step and later ones (the step in flight) are kept, moved to
        ``/interrupted/NNNN-K`` (K the attempt), never deleted."""
        self = cls.__new__(cls)
        self.path = Path(path)
        self._devices(plan)
        try:
            self.file = f = _writable(self.path, "r+")
        except OSError as exc:
            if "lock" in str(exc).lower():
                raise RunFileError(f"{path}: open for writing by another process (is the run still going?)") from None
            raise RunFileError(f"{path}: cannot be opened for writing ({exc})") from None
        try:
            self._make_reserve("resume the run")
        except BaseException:
            f.close()
            raise
        self.first_step = self.completed = first_step
        for key in sorted(f["steps"]):
            if int(key) >= first_step:
                attic = f.require_group("interrupted")
                f.move(f"steps/{key}", f"interrupted/{key}-{sum(k.startswith(key) for k in attic)}")
        # the link counters so far: the new session's devices count from zero, the file's counters go on
        self._link_before = {"table": _link_counters(f["table"])} | {name: _link_counters(g) for name, g in f["imus"].items()}
        resumes = json.loads(f.attrs.get("resumes", "[]"))
        resumes.append({"utc": utc_now(), "from_step": first_step, "software_version": software_version,
                        "previous_status": str(f.attrs["status"]), "previous_reason": str(f.attrs["abort_reason"])})
        f.attrs.update(status="running", abort_reason="", ended_utc="", steps_completed=first_step, resumes=json.dumps(resumes))
        self.store()
        return self

    # -- writing, guarded ------------------------------------------------------------------------
    def store(self, action=None, growth: int = 0, what: str = "", sync: bool = False) -> None:
        """Run ``action`` (writes to the file), then flush (and ``fsync``).
        ``growth``: the bytes ``action`` adds, checked against the room left
        first. Raises :class:`RunWriteError` at the first write that fails or
        would not fit; after that, writes go on in the reserve's room and
        failures only mark the file ``broken``."""
        if self.broken:
            return
        if self.failure is None and growth:
            room, bound = available_bytes(self.path, keep=self.reserve.size)
            if room < growth + METADATA_ROOM:
                raise self._failed(f"disk full: {megabytes(room)} {bound}; {what} need {megabytes(growth + METADATA_ROOM)}")

        def attempt() -> None:
            if action is not None:
                action()
            self.file.flush()
            if sync:
                os.fsync(self.file.id.get_vfd_handle())

        try:
            attempt()
        except (OSError, RuntimeError) as exc:  # h5py reports failed writes as RuntimeError
            first = self.failure is None
            failure = self._failed(write_problem(self.path, exc))
            try:
                attempt()  # HDF5 recovers from a failed flush when a retry finds room
            except (OSError, RuntimeError) as again:
                self.broken = True
                log.error("the run file cannot be completed: %s", write_problem(self.path, again))
            if first:
                raise failure from None

    def _failed(self, message: str) -> RunWriteError:
        """Note the first failure and let the reserve go, for the last writes."""
        if self.failure is None:
            self.failure = RunWriteError(message)
        self.reserve.release()
        return self.failure

    def start(self, clock_now: float = 0.0) -> None:
        """The sequencer starts, at bench time ``clock_now`` (s). ``started_utc``
        is the UTC time of bench time 0, so that a resumed hardware run's clock
        can go on counting from it, gap between sessions included."""
        if not self.first_step:
            zero = datetime.now(timezone.utc) - timedelta(seconds=clock_now)
            self.file.attrs["started_utc"] = zero.isoformat(timespec="milliseconds").replace("+00:00", "Z")
        self.store()

    def begin_step(self, step: PlanStep, mounts: dict[str, np.ndarray]) -> StepWriter:
        """Start a step; ``mounts`` are each IMU's body-to-platform matrix during it."""
        return StepWriter(self, step, mounts)

    def set_link_statistics(self, statistics: dict[str, dict[str, int]]) -> None:
        """Link counters (CRC errors, drops, ...) of this session's devices, stored
        cumulative over the run's sessions as ``link_*`` attributes of ``/table``
        and ``/imus/NAME``."""
        if self.broken:
            return
        for device, counters in statistics.items():
            group = self.file["table"] if device == "table" else self.file["imus"][device]
            before = self._link_before.get(device, {})
            group.attrs.update({f"link_{k}": int(v) + before.get(k, 0) for k, v in counters.items()})

    def durable(self) -> None:
        """Flush HDF5's buffers and have the OS put them on disk: what a step
        end promises must survive a power cut, not only a killed process."""
        self.store(sync=True)

    def step_completed(self) -> None:
        self.completed += 1
        self.file.attrs["steps_completed"] = self.completed
        self.durable()

    def finish(self, status: str, reason: str = "", **attrs) -> None:
        """Mark the run ``status`` (with ``attrs``), put it on disk and close it.
        Never raises for a failed write: a file that cannot be completed is left
        ``broken``, open (closing it would crash HDF5) and as it is on disk."""
        if status not in STATUSES:
            raise ValueError(status)
        if not self.broken:
            self.file.attrs.update(status=status, abort_reason=reason, ended_utc=utc_now(), **attrs)
            try:
                self.durable()
            except RunWriteError:
                pass  # retried in the reserve's room; self.broken says whether that held
        if not self.broken:
            self.file.close()
        self.reserve.release()


def _writable(path: Path, mode: str) -> h5py.File:
    """A run file open for writing the crash-safe way: samples straight to
    disk (:data:`NO_CHUNK_CACHE`), metadata in large blocks
    (:data:`META_BLOCK`), and none of it written by HDF5 on its own between
    the writer's flushes (the metadata cache never evicts: a run file's
    metadata is a few MiB), so that what is on disk is what the last flush
    put there."""
    f = h5py.File(path, mode, rdcc_nbytes=NO_CHUNK_CACHE, meta_block_size=META_BLOCK)
    config = f.id.get_mdc_config()
    config.incr_mode = config.flash_incr_mode = config.decr_mode = 0  # H5C_*__off: what turning evictions off requires
    config.evictions_enabled = False
    f.id.set_mdc_config(config)
    return f


class RunRecorder:
    """The run store as a subscriber of the sequencer's events
    (:mod:`bench.events`): each event becomes its writes to the run file,
    under :class:`RunWriter`'s durability rules (a step's data flushed as it
    comes, the file put on disk at every step end). A step a resumed
    simulated run executes again (``stored``) is not written."""

    def __init__(self, writer: RunWriter):
        self.writer = writer
        self.step: StepWriter | None = None

    def __call__(self, event: Event) -> None:
        w = self.writer
        match event:
            case TableBlock(states=states):
                if self.step is not None:
                    self.step.add_table(states)
            case ImuBlock(imu=name, samples=samples):
                if self.step is not None:
                    self.step.add_imu(name, samples)
            case ChamberBlock(states=states):
                if self.step is not None:
                    self.step.add_chamber(states)
            case StepStarted(step=step, t=t, mounts=mounts, stored=stored):
                self.step = None if stored else w.begin_step(step, mounts)
                if self.step is not None:
                    self.step.set(t_start=t)
            case PromptAnswered(by=by, utc=utc):
                if self.step is not None:
                    self.step.set(answered_by=by, answered_utc=utc)
            case StepTimes(record_start=start, record_end=end, settled_at=settled):
                if self.step is not None:
                    self.step.set(record_start=start, record_end=end, **({} if settled is None else {"settled_at": settled}))
            case StepFinished(status=status, t=t):
                if self.step is not None:  # a finish that fails keeps the step, for the incomplete one after it
                    self.step.finish(status, t_end=t)
                    self.step = None
                    if status == "complete":
                        w.step_completed()
            case LinkStatistics(counters=counters):
                w.set_link_statistics(counters)
            case RunStarted(t=t):
                w.start(t)
            case RunFinished(status=status, reason=reason, table_stopped=stopped, stopped_by=by):
                w.finish(status, reason, table_stopped=stopped, stopped_by=by)


@dataclass(frozen=True)
class ImportedStep:
    """One step of an imported recording: its rows ``[lo, hi)`` of the
    recording, what it was (``position`` or ``rate`` from the reference's
    segments, ``wait`` for a recording without one) and its measurement
    window, s."""

    kind: str
    name: str
    tags: tuple[str, ...]
    source: str  # "FILE: rows A-B", the recording's data rows, 1-based
    lo: int
    hi: int
    record: tuple[float, float]
    command: dict


@dataclass(frozen=True)
class ImportedRecording:
    """What ``bench import`` stores: one IMU's samples (SI, body frame) with
    their reference inputs (``None`` when the recording has none), cut into
    steps, and where they came from."""

    run_id: str
    mode: str  # import | replay
    software_version: str
    operator: str
    serial: str
    name: str  # the procedure_name: "import of FILE"
    description_name: str  # import.yaml
    description: str  # its text: the import's settings and declared analyses
    site: tuple[float, float] | None  # (latitude rad, height m), None when not given
    rate_hz: float
    time: np.ndarray
    counter: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    ref_rate: np.ndarray | None
    ref_force: np.ndarray | None
    steps: tuple[ImportedStep, ...]
    attrs: dict  # import_source_* and, for a replay, replay_source_*


REFERENCE_COLUMNS = {"reference_rate": ((3,), np.float64, "rad/s"), "reference_force": ((3,), np.float64, "m/s^2")}


def write_imported_run(path: str | Path, rec: ImportedRecording) -> None:
    """Write an imported recording as a complete run file (format version 2,
    docs/run-format.md#imported-recordings): made under a hidden name and
    renamed once on disk, never over an existing file; a disk without room for
    it is refused before anything is written."""
    path = Path(path)
    columns = IMU_COLUMNS | (REFERENCE_COLUMNS if rec.ref_rate is not None else {})
    need = len(rec.time) * _row_bytes(columns) + (len(rec.steps) + 4) * METADATA_ROOM
    existing = next(p for p in (path, *path.parents) if p.exists())  # the room is checked before a folder is made
    room, bound = available_bytes(existing / "probe" if existing.is_dir() else existing, keep=0)
    if room < need:
        raise RunWriteError(f"disk full: {megabytes(room)} {bound}; the imported run needs {megabytes(need)}")
    ensure_folder(path.parent)
    if path.exists():
        raise FileExistsError(f"{path}: a run file is never written over")
    partial = path.with_name(f".{path.name}.partial")
    try:
        with _interrupts_deferred() as interrupted:
            with h5py.File(partial, "w") as f:
                _fill_imported(f, rec, columns)
                f.flush()
                os.fsync(f.id.get_vfd_handle())
        if interrupted:
            raise KeyboardInterrupt
        os.rename(partial, path)
    except BaseException as exc:
        partial.unlink(missing_ok=True)
        if isinstance(exc, (OSError, RuntimeError)):
            raise RunWriteError(write_problem(path, exc)) from None
        raise
    fsync_directory(path.parent)


@contextmanager
def _interrupts_deferred():
    """Hold Ctrl-C (SIGINT) while HDF5 writes: raised inside h5py's callbacks
    it can be swallowed ("Exception ignored") and the write go on. Yields a
    list that is non-empty if one came; the caller then stops."""
    came: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield came
        return
    previous = signal.signal(signal.SIGINT, lambda *_: came.append(1))
    try:
        yield came
    finally:
        signal.signal(signal.SIGINT, previous)


def _fill_imported(f: h5py.File, rec: ImportedRecording, columns: dict) -> None:
    now = utc_now()
    f.attrs.update(
        format=FORMAT, format_version=2, run_id=rec.run_id, status="complete", mode=rec.mode, created_utc=now,
        started_utc=now, ended_utc=now, software_version=rec.software_version, procedure_name=rec.name,
        procedure_path=rec.description_name, procedure_sha256=hashlib.sha256(rec.description.encode()).hexdigest(),
        station_name="imported recording", station_path="", station_sha256=hashlib.sha256(b"").hexdigest(),
        operator=rec.operator, seed=-1, abort_reason="", stopped_by="", steps_planned=len(rec.steps),
        steps_completed=len(rec.steps), estimated_duration_s=float(rec.time[-1] - rec.time[0]),
        dut_serials=json.dumps({"imu": rec.serial}), **rec.attrs,
    )
    src = f.create_group("source")
    src.create_dataset("procedure", data=rec.description, dtype=_STR)
    src.create_dataset("station", data="", dtype=_STR)
    ds = src.create_group("procedure_files").create_dataset("000", data=rec.description, dtype=_STR)
    ds.attrs.update(path=rec.description_name, relative_path=rec.description_name,
                    sha256=hashlib.sha256(rec.description.encode()).hexdigest())
    f.create_dataset("plan", data=json.dumps([
        {"index": i, "name": s.name, "tags": list(s.tags), "source": s.source,
         "estimated_start_s": float(rec.time[s.lo]), "estimated_duration_s": float(rec.time[s.hi - 1] - rec.time[s.lo]),
         **s.command} for i, s in enumerate(rec.steps)]), dtype=_STR)
    site = f.create_group("site")
    if rec.site is None:
        site.attrs.update(known=False, latitude_rad=math.nan, height_m=math.nan, heading_rad=0.0,
                          gravity_m_s2=math.nan, earth_rate_enu_rad_s=np.full(3, math.nan))
    else:
        lat, height = rec.site
        site.attrs.update(known=True, latitude_rad=lat, height_m=height, heading_rad=0.0,
                          gravity_m_s2=normal_gravity(lat, height),
                          earth_rate_enu_rad_s=earth_rate_enu(lat))
    f.create_group("table").attrs.update(
        backend="none", model="", axis_names=[], axis_vectors=np.zeros((0, 3)), ranges_rad="[]", rate_limits_rad_s=[],
        acceleration_limits_rad_s2=[], state_rate_hz=0.0)
    f.create_group("imus").create_group("imu").attrs.update(
        serial=rec.serial, backend="recording", model="", sample_rate_hz=rec.rate_hz, mount=np.eye(3), lever_arm_m=np.zeros(3))
    steps = f.create_group("steps")
    for i, s in enumerate(rec.steps):
        rows = slice(s.lo, s.hi)
        g = steps.create_group(f"{i:04d}")
        g.attrs.update(
            index=i, kind=s.kind, name=s.name, tags=json.dumps(list(s.tags)), source=s.source,
            command=json.dumps(s.command), status="complete", t_start=float(rec.time[s.lo]),
            t_end=float(rec.time[s.hi - 1]), settled_at=s.record[0], record_start=s.record[0], record_end=s.record[1],
            estimated_duration=float(rec.time[s.hi - 1] - rec.time[s.lo]))
        table = g.create_group("table")
        for name, (shape, dtype, unit) in _table_columns(0).items():
            table.create_dataset(name, shape=(0, *shape), dtype=dtype).attrs["unit"] = unit
        table.attrs["n_samples"] = 0
        ig = g.create_group("imu").create_group("imu")
        values = {"time": rec.time[rows], "counter": rec.counter[rows], "gyro": rec.gyro[rows],
                  "accel": rec.accel[rows], "temperature": np.full(s.hi - s.lo, np.nan, np.float32),
                  "status": np.zeros(s.hi - s.lo, np.uint16)}
        if rec.ref_rate is not None:
            values |= {"reference_rate": rec.ref_rate[rows], "reference_force": rec.ref_force[rows]}
        for name, (shape, dtype, unit) in columns.items():
            ig.create_dataset(name, data=np.asarray(values[name], dtype=dtype)).attrs["unit"] = unit
        ig.attrs.update(sample_rate_hz=rec.rate_hz, mount=np.eye(3), n_samples=s.hi - s.lo)


def _link_counters(group: h5py.Group) -> dict[str, int]:
    return {k[len("link_"):]: int(v) for k, v in group.attrs.items() if k.startswith("link_")}


def plan_entry(step: PlanStep, axis_names: tuple[str, ...]) -> dict:
    return {"index": step.index, "name": step.name, "tags": list(step.tags), "source": step.source,
            "estimated_start_s": step.estimated_start, "estimated_duration_s": step.estimated_duration,
            **step.command(axis_names)}


def _write_truth(g: h5py.Group, model, temperature: float, temperature_noise: float = 0.0) -> None:
    if model.thermal is not None:  # the temperature coefficients, per degC^j, j = 1.. (rows)
        th = model.thermal
        g.attrs.update(thermal_reference_degC=th.reference, thermal_accel_matrix=th.accel_matrix,
                       thermal_accel_bias=th.accel_bias, thermal_gyro_matrix=th.gyro_matrix,
                       thermal_gyro_bias=th.gyro_bias)
        if th.has_hysteresis:
            g.attrs.update(thermal_hysteresis_accel=th.hysteresis_accel, thermal_hysteresis_gyro=th.hysteresis_gyro,
                           thermal_hysteresis_width_degC=th.hysteresis_width)
    for triad, shape in (("accel", model.accel_nonlinearity), ("gyro", model.gyro_nonlinearity)):
        if shape is not None:  # the scale factor's asymmetry and nonlinearity (analysis.error_model.ScaleFactorNonlinearity)
            g.attrs.update({f"{triad}_linearity_full_scale": shape.full_scale, f"{triad}_linearity_asymmetry": shape.asymmetry,
                            f"{triad}_linearity_quadratic": shape.quadratic, f"{triad}_linearity_cubic": shape.cubic})
    g.attrs.update(
        accel_matrix=model.accel_matrix, accel_bias=model.accel_bias, gyro_matrix=model.gyro_matrix,
        gyro_bias=model.gyro_bias, g_sensitivity=model.g_sensitivity, temperature_degC=temperature,
        temperature_noise_K=temperature_noise,
    )
    for triad, s in (("accel", model.accel_stochastic), ("gyro", model.gyro_stochastic)):
        g.attrs.update({
            f"{triad}_bias_instability": s.bias_instability, f"{triad}_correlation_time_s": s.correlation_time,
            f"{triad}_noise_density": s.noise_density, f"{triad}_quantisation": s.quantisation,
        })


# -- reading -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepInfo:
    index: int
    kind: str
    name: str
    status: str
    t_start: float
    t_end: float
    record_start: float
    record_end: float
    samples: dict[str, int]
    command: dict
    answered_by: str | None = None  # a prompt step's: who answered, and where
    answered_utc: str | None = None


@dataclass(frozen=True)
class RunInfo:
    path: str
    attrs: dict
    steps: tuple[StepInfo, ...]
    imus: dict[str, dict]

    @property
    def status(self) -> str:
        return self.attrs["status"]

    @property
    def shown_status(self) -> str:
        """``running`` in a file nobody writes any more means the run was interrupted."""
        return "interrupted" if self.status == "running" else self.status


# what every run file this software wrote holds; a file without it is refused with its name
_REQUIRED_ATTRS = (
    "run_id", "status", "mode", "created_utc", "started_utc", "ended_utc", "software_version", "procedure_name",
    "procedure_path", "procedure_sha256", "station_name", "station_path", "station_sha256", "operator", "seed",
    "abort_reason", "steps_planned", "steps_completed", "dut_serials",
)
_REQUIRED_GROUPS = ("source", "source/procedure_files", "site", "table", "imus", "steps")
_REQUIRED_DATASETS = ("plan", "source/station")
# (attribute, low, high): a site the bench itself could have written
_SITE = (("latitude_rad", -math.pi / 2, math.pi / 2), ("height_m", -1e3, 1e5), ("heading_rad", -4 * math.pi, 4 * math.pi),
         ("gravity_m_s2", 9.7, 9.9))


def _check_site(attrs: dict, path: Path) -> None:
    if _plain(attrs.get("known", True)) is False:  # an imported recording without --latitude
        return
    for name, low, high in _SITE:
        try:
            value = float(attrs[name])
        except (KeyError, TypeError, ValueError):
            raise RunFileError(f"{path}: /site lacks a numeric {name}") from None
        if not low <= value <= high:  # NaN fails too
            raise RunFileError(f"{path}: /site {name} is {value!r}, expected a value from {low:g} to {high:g}")


def _check_layout(f: h5py.File, path: Path) -> None:
    raw = _plain(f.attrs.get("format_version", -1))
    whole = isinstance(raw, int) and not isinstance(raw, bool) or isinstance(raw, float) and raw.is_integer()
    if not whole:
        raise RunFileError(f"{path}: format_version is {raw!r}, expected a whole number")
    version = int(raw)
    if version > FORMAT_VERSION:
        raise RunFileError(f"{path}: run-file format version {version} is newer than this software reads ({FORMAT_VERSION}); upgrade bench")
    if version < 1:
        raise RunFileError(f"{path}: format_version is {version}, expected 1 to {FORMAT_VERSION}")
    missing = [k for k in _REQUIRED_ATTRS if k not in f.attrs] + [f"/{g}" for g in _REQUIRED_GROUPS if not isinstance(f.get(g), h5py.Group)]
    missing += [f"/{d}" for d in _REQUIRED_DATASETS if not isinstance(f.get(d), h5py.Dataset)]
    if missing:
        raise RunFileError(f"{path}: not a complete run file: it lacks {', '.join(missing)}")
    _check_site(dict(f["site"].attrs), path)
    status = _plain(f.attrs["status"])
    if status not in STATUSES:
        raise RunFileError(f"{path}: status is {status!r}, expected one of {', '.join(STATUSES)}")
    dut_serials(f.attrs["dut_serials"], path)


def dut_serials(text, path: str | Path) -> dict[str, str]:
    """The run's {imu: DUT serial}, checked: a JSON object of strings."""
    try:
        value = json.loads(_plain(text))
    except (TypeError, ValueError):
        raise RunFileError(f"{path}: attribute dut_serials is not valid JSON") from None
    if not isinstance(value, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
        raise RunFileError(f"{path}: attribute dut_serials must map IMU names to serial strings")
    return value


def open_run(path: str | Path) -> h5py.File:
    """Open a run file for reading, checking that it is one this software reads."""
    path = Path(path)
    if not path.exists():
        raise RunFileError(f"{path}: no such file")
    if path.is_dir():
        raise RunFileError(f"{path}: is a folder, not a run file")
    deadline = time.monotonic() + LIVE_RETRY_S
    while True:
        try:
            # no lock: a run in progress holds the file's write lock, and must stay listable
            f = h5py.File(path, "r", locking=False)
            break
        except OSError as exc:
            if not is_being_written(path):
                raise RunFileError(f"{path}: not a readable HDF5 file ({exc})") from None
            if time.monotonic() > deadline:  # caught, again and again, between the writer growing the file and its flush
                raise RunFileError(f"{path}: the run is being written right now and its file was caught mid-write; "
                                   "try again in a moment") from None
            time.sleep(0.1)
    try:
        fmt = _plain(f.attrs.get("format"))
        if fmt != FORMAT:
            raise RunFileError(f"{path}: not a bench run file (format attribute is {fmt!r}, expected {FORMAT!r})")
        _check_layout(f, path)
    except BaseException:
        f.close()
        raise
    return f


def is_being_written(path: str | Path) -> bool:
    """True while another process holds the run file open for writing (a live
    run: HDF5's writer holds an exclusive flock on it); False for a file
    nobody writes, even if it says ``running``, and for a file that is not there."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except BlockingIOError:
        return True
    except OSError:  # a file system without locks: nothing to tell
        return False
    finally:
        os.close(fd)


def read_run_info(path: str | Path) -> RunInfo:
    with open_run(path) as f:
        attrs = {k: _plain(v) for k, v in f.attrs.items()}
        steps = []
        for key in sorted(f["steps"]):
            g = f["steps"][key]
            a = g.attrs
            try:
                samples = {name: int(g["imu"][name]["time"].shape[0]) for name in g.get("imu", {})}
                steps.append(StepInfo(
                    int(a["index"]), str(_plain(a["kind"])), str(_plain(a["name"])), str(_plain(a["status"])), float(a["t_start"]),
                    float(a["t_end"]), float(a["record_start"]), float(a["record_end"]), samples, json.loads(_plain(a["command"])),
                    *(str(_plain(a[k])) if k in a else None for k in ("answered_by", "answered_utc")),
                ))
            except (KeyError, TypeError, ValueError) as exc:
                raise RunFileError(f"{path}: step {key} is malformed ({type(exc).__name__}: {exc})") from None
        imus = {name: {k: _plain(v) for k, v in g.attrs.items()} for name, g in f["imus"].items()}
    return RunInfo(str(path), attrs, tuple(steps), imus)


@dataclass(frozen=True)
class RunSources:
    """What a run was made from: its plan as stored (JSON entries), the
    station file's text, and every procedure file as (path, text), the
    procedure itself first."""

    plan: list[dict]
    station_text: str
    procedure_files: tuple[tuple[str, str], ...]


def read_sources(path: str | Path) -> RunSources:
    with open_run(path) as f:
        try:
            files = tuple((str(ds.attrs["path"]), ds[()].decode()) for _, ds in sorted(f["source/procedure_files"].items()))
            station = f["source/station"][()].decode()
        except (KeyError, AttributeError, UnicodeDecodeError) as exc:
            raise RunFileError(f"{path}: the stored procedure files or station text are malformed ({exc})") from None
        try:
            plan = json.loads(_plain(f["plan"][()]))
        except (TypeError, ValueError):
            raise RunFileError(f"{path}: /plan is not valid JSON") from None
        if not files or not isinstance(plan, list):
            raise RunFileError(f"{path}: /plan or /source/procedure_files is empty or malformed")
        return RunSources(plan, station, files)


def read_step(path: str | Path, index: int) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """One step's data: ({imu name: {column: array}}, {table column: array})."""
    with open_run(path) as f:
        key = f"{index:04d}"
        if key not in f["steps"]:
            raise RunFileError(f"{path}: the run has no step {index}")
        g = f["steps"][key]
        imus = {name: {col: ds[()] for col, ds in ig.items()} for name, ig in g.get("imu", {}).items()}
        table = {col: ds[()] for col, ds in g["table"].items()}
    return imus, table


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value


ANALYSIS_FORMAT, ANALYSIS_VERSION = "bench-analysis", 1


def run_folder(path: str | Path) -> Path:
    """``RUN/`` beside ``RUN.h5``: the run's analyses, records and per-DUT results."""
    return Path(path).with_suffix("")


def analysis_path(path: str | Path) -> Path:
    """Where a run's analyses are stored: ``RUN/analysis.h5`` beside ``RUN.h5``.

    A finished run file is never written again (its SHA-256 in a record must
    stay true, and a failed write must not harm the raw data): analyses go
    to this separate file, which is replaced whole and atomically."""
    return run_folder(path) / "analysis.h5"


def _analysis_image(path: Path, run_id: str, update) -> bytes:
    """The analysis store's bytes after ``update(h5py.File)``: built in memory,
    so a full disk can only fail the final (atomic) write, never HDF5's."""
    store = analysis_path(path)
    buffer = io.BytesIO(store.read_bytes() if store.exists() else b"")
    with h5py.File(buffer, "a" if buffer.getbuffer().nbytes else "w") as f:
        if f.attrs.get("run_id", run_id) != run_id:
            raise RunFileError(f"{store}: holds the analyses of run {_plain(f.attrs['run_id'])}, not of {run_id}")
        f.attrs.update(format=ANALYSIS_FORMAT, format_version=ANALYSIS_VERSION, run_id=run_id)
        update(f)
    return buffer.getvalue()


def write_analysis(path: str | Path, name: str, imu: str, attrs: dict, tables: dict[str, np.ndarray]) -> None:
    """Store an analysis result under ``NAME/IMU`` in the run's analysis store
    (:func:`analysis_path`), replacing an earlier one of the same name. The
    run file is only read; on any failure the store keeps its old content."""
    path = Path(path)
    with open_run(path) as f:
        if f.attrs["status"] != "complete":
            raise RunFileError(f"{path}: the run is {_plain(f.attrs['status'])}, not complete; it cannot be analysed")
        run_id = str(_plain(f.attrs["run_id"]))

    def update(store: h5py.File) -> None:
        group = store.require_group(name)
        if imu in group:
            del group[imu]
        g = group.create_group(imu)
        g.attrs.update({"analysed_utc": utc_now(), **attrs})
        for key, value in tables.items():
            value = np.asarray(value)
            g.create_dataset(key, data=value.astype(_STR) if value.dtype.kind == "U" else value)

    write_bytes_atomic(analysis_path(path), _analysis_image(path, run_id, update))


def _analysis_group(path: str | Path, name: str):
    """Context-managed ``(file, group)`` of analysis ``name``: from the analysis
    store, else from ``/analysis`` inside the run file (older versions wrote
    there); ``(None, None)`` when there is none."""
    store = analysis_path(path)
    if store.exists():
        try:
            f = h5py.File(store, "r", locking=False)
        except OSError as exc:
            raise RunFileError(f"{store}: the analysis store cannot be read ({exc})") from None
        if name in f:
            return f, f[name]
        f.close()
    f = open_run(path)
    if "analysis" in f and name in f["analysis"]:
        return f, f["analysis"][name]
    f.close()
    return None, None


def read_analysis(path: str | Path, name: str) -> dict[str, dict]:
    """{imu: {attribute: value}} of analysis ``name`` ({} when absent)."""
    f, group = _analysis_group(path, name)
    if f is None:
        return {}
    with f:
        return {imu: {k: _plain(v) for k, v in g.attrs.items()} for imu, g in group.items()}


def read_analysis_tables(path: str | Path, name: str, imu: str) -> dict[str, np.ndarray]:
    f, group = _analysis_group(path, name)
    if f is None:
        return {}
    with f:
        return {k: ds[()] for k, ds in group[imu].items()} if imu in group else {}


def analysis_digest(path: str | Path, names) -> str:
    """:func:`reports.run_results.analyses_digest` of the run's stored analyses ``names``."""
    return analyses_digest({name: read_analysis(path, name) for name in RESULT_DOCUMENTS if name in names}, names)


def read_run_results(path: str | Path) -> RunResults:
    """The run and its stored analyses as the reports take them (loaded once).
    The file's hash is computed meanwhile on a second thread (hashlib lets
    go of the interpreter while it hashes): 0.3-0.4 s of a 524 MB static run."""
    with ThreadPoolExecutor(1) as pool:
        sha256 = pool.submit(file_sha256, path)
        return _run_results(path, sha256)


def _run_results(path: str | Path, sha256: Future) -> RunResults:
    info = read_run_info(path)
    sources = read_sources(path)
    analyses = {name: found for name in RESULT_DOCUMENTS if (found := read_analysis(path, name))}
    tables = {name: {imu: read_analysis_tables(path, name, imu) for imu in found} for name, found in analyses.items()}
    sums: dict[str, list[float]] = {}
    with RunReader(path) as run:
        site, table = run.group_attrs("site"), run.group_attrs("table")
        for step in run.steps():
            for imu in step.imus:
                t = np.asarray(step.imu_column(imu, "temperature"), dtype=float)
                t = t[np.isfinite(t)]
                total = sums.setdefault(imu, [0.0, 0])
                total[0], total[1] = total[0] + float(t.sum()), total[1] + len(t)
    return RunResults(
        path=str(Path(path).resolve()), sha256=sha256.result(), attrs=info.attrs, imus=info.imus, site=site, table=table,
        procedure_text=sources.procedure_files[0][1], station_text=sources.station_text, analyses=analyses, tables=tables,
        temperatures={imu: total / n for imu, (total, n) in sums.items() if n}, folder=run_folder(path))


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class StepCheck:
    """What a step's stored data can be trusted for. ``rows`` per series
    (``table``, each IMU, the chamber) as stored, ``valid`` the leading rows
    that pass: times strictly increasing (and IMU counters) and after the
    series' last valid row in the steps before (the first step's, and a
    series' first: none more than 5 s before the step began). A zero-filled
    row written by a crash is caught here; what the devices made between two
    steps, however long the pause and whenever it was drained, is the later
    step's and continues the series. A complete step must have all rows
    valid and as many as its ``n_samples``."""

    key: str
    status: str
    rows: dict[str, int]
    valid: dict[str, int]
    problems: tuple[str, ...]

    @property
    def intact(self) -> bool:
        return self.status == "complete" and not self.problems


def _valid_rows(time: np.ndarray, counter: np.ndarray | None, since: float, after: float | None = None) -> int:
    """Leading rows with increasing times (and counters), each after ``after`` (the series' last valid
    row before this step), or without one no more than 5 s before ``since``."""
    bad = time <= after if after is not None else time < since - 5.0  # a row of zeros, or garbage
    bad[1:] |= ~(np.diff(time) > 0)
    if counter is not None:
        bad[1:] |= ~(np.diff(counter) > 0)
    first = np.flatnonzero(bad)
    return int(first[0]) if len(first) else len(time)


def check_run(path: str | Path) -> list[StepCheck]:
    """Verify every stored step of a run file (see :class:`StepCheck`)."""
    checks = []
    with open_run(path) as f:
        last: dict[str, float] = {}  # per series, the time of its last valid row so far
        for key in sorted(f["steps"]):
            try:
                checks.append(_check_step(f, key, last))
            except (KeyError, TypeError, ValueError) as exc:
                status = str(_plain(f["steps"][key].attrs.get("status", "?")))
                checks.append(StepCheck(key, status, {}, {}, (f"malformed ({type(exc).__name__}: {exc})",)))
    return checks


def require_intact(path: str | Path, doing: str) -> None:
    """Refuse (RunFileError) a run any of whose complete steps fails :func:`check_run`."""
    for c in check_run(path):
        if c.status == "complete" and c.problems:
            raise RunFileError(f"{path}: step {c.key}: {c.problems[0]}; the run file is damaged, nothing was {doing}")


def _check_step(f: h5py.File, key: str, last: dict[str, float]) -> StepCheck:
    """One step of :func:`check_run`; ``last`` (per series, the time of its last valid row in the steps
    before, bench time s) is updated with this step's."""
    g = f["steps"][key]
    status = str(_plain(g.attrs["status"]))
    t_start = float(g.attrs["t_start"])
    since = -math.inf if math.isnan(t_start) else t_start
    series = ({"table": (g["table"], None)} | {name: (ig, "counter") for name, ig in g.get("imu", {}).items()}
              | ({"chamber": (g["chamber"], None)} if "chamber" in g else {}))
    rows, valid, problems = {}, {}, []
    if status == "complete":
        problems += [f"{name}: no data stored" for name in f["imus"] if name not in series]
    for name, (sg, counter) in series.items():
        time = sg["time"][()]
        rows[name] = len(time)
        valid[name] = _valid_rows(time, sg[counter][()] if counter else None, since, last.get(name))
        if valid[name]:
            last[name] = float(time[valid[name] - 1])
        if status == "complete":
            if valid[name] != len(time):
                problems.append(f"{name}: row {valid[name]} of {len(time)} is out of order or zero-filled")
            if int(sg.attrs.get("n_samples", -1)) != len(time):
                problems.append(f"{name}: {len(time)} rows stored, n_samples says {sg.attrs.get('n_samples')}")
    return StepCheck(key, status, rows, valid, tuple(problems))


class StepView:
    """One stored step, read on demand: attributes, table state, IMU samples."""

    def __init__(self, group: h5py.Group):
        self._g = group
        self.key = group.name.rsplit("/", 1)[-1]
        self.attrs = {k: _plain(v) for k, v in group.attrs.items()}
        self.imus = list(group["imu"]) if "imu" in group else []

    def table(self) -> dict[str, np.ndarray]:
        return {name: ds[()] for name, ds in self._g["table"].items()}

    def chamber(self) -> dict[str, np.ndarray] | None:
        """The chamber readings stored with the step (a station with a chamber), else None."""
        return {name: ds[()] for name, ds in self._g["chamber"].items()} if "chamber" in self._g else None

    def table_length(self) -> int:
        return int(self._g["table/time"].shape[0])

    def has_reference(self, imu: str) -> bool:
        """The step stores the reference inputs at every sample (an imported recording)."""
        return "reference_rate" in self._g["imu"][imu]

    def imu_attrs(self, imu: str) -> dict:
        return {k: _plain(v) for k, v in self._g["imu"][imu].attrs.items()}

    def record_rows(self, imu: str) -> tuple[int, int]:
        """Row range [lo, hi) of an IMU's samples inside the step's record window."""
        t = self._g["imu"][imu]["time"][()]
        start, end = float(self.attrs["record_start"]), float(self.attrs["record_end"])
        return int(np.searchsorted(t, start, "left")), int(np.searchsorted(t, end, "right"))

    def imu_column(self, imu: str, column: str, lo: int | None = None, hi: int | None = None, component: int | None = None):
        """``column`` (time, gyro, accel, ...) of an IMU, rows lo:hi, one component if given."""
        ds = self._g["imu"][imu][column]
        rows = slice(lo, hi)
        return ds[rows] if component is None else ds[rows, component]


class RunReader:
    """Read access to a run file for the analyses: they see dicts and arrays, never HDF5."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f = open_run(path)
        self.attrs = {k: _plain(v) for k, v in self._f.attrs.items()}

    def __enter__(self) -> "RunReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._f.close()

    def group_attrs(self, name: str) -> dict:
        """Attributes of ``/table``, ``/site`` or ``/imus/NAME``."""
        return {k: _plain(v) for k, v in self._f[name].attrs.items()}

    @property
    def imu_names(self) -> list[str]:
        return list(self._f["imus"])

    def truth(self, imu: str) -> dict[str, np.ndarray] | None:
        g = self._f["imus"][imu]
        return {k: np.array(v) for k, v in g["truth"].attrs.items()} if "truth" in g else None

    def steps(self) -> list[StepView]:
        return [StepView(self._f["steps"][key]) for key in sorted(self._f["steps"])]

    def step(self, index: int) -> StepView | None:
        key = f"{index:04d}"
        return StepView(self._f["steps"][key]) if key in self._f["steps"] else None
