"""Station files: which table and IMUs make up a bench, and where it stands.

:func:`load_station` reads and validates a station YAML into a frozen
:class:`StationConfig`; nothing is connected or moved. The built-in simulated
station (``bench/stations/simulated.yaml``) is used when no file is given.
The format is documented in ``docs/station.md``, with the plausible range
of every number (a height of 1e9 m would give a "local gravity" of
7e5 m/s^2; such values are refused with the file and line).
"""

from __future__ import annotations

import datetime
import hashlib
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.earth import HEIGHT_RANGE, Site
from analysis.error_model import ImuErrorModel, ScaleFactorNonlinearity, Stochastic, ThermalErrors
from analysis.kinematics import AxisChain
from common import units as u
from bench.schema import (
    read_axis, read_bounded, read_identifier, read_label, read_matrix, read_rotation, read_serial, read_triple,
)
from common.yamlfile import Node, load_file, load_text
from drivers.chamber.config import ChamberConfig, F4TLink, ThermalModel
from drivers.imu.stim300 import Stim300Link
from drivers.imu.stim300_format import ACCEL_LSB, IDENTIFIERS, layout
from drivers.table.config import AxisConfig, ServoConfig, TableConfig
from drivers.table.modbus import ModbusLink
from drivers.table.modbus_map import WORD_ORDERS

TABLE_BACKENDS = ("simulated", "modbus")
CHAMBER_BACKENDS = ("simulated", "f4t")
IMU_BACKENDS = ("simulated", "stim300")
STIM300_RATES_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0)
BUILTIN_STATION = "simulated.yaml"
# Plausible ranges (SI): beyond them a value is a typo or a unit mistake.
MAX_HEADING = 2 * math.pi
MAX_RANGE_ANGLE = 20 * math.pi  # rad: a limited axis' cable wrap, ten turns either way
MAX_RATE = math.radians(36_000.0)  # rad/s: 100 rev/s
MAX_ACCELERATION = math.radians(100_000.0)  # rad/s^2
MAX_STATE_RATE = 10_000.0  # Hz
MAX_SAMPLE_RATE = 10_000.0  # Hz
MAX_WINDOW = math.radians(10.0)  # rad, rad/s: the table's own in-position and at-rate bands
SERVO_FREQUENCY_RANGE = (0.1, 200.0)  # Hz
MAX_LEVER_ARM = 2.0  # m, per component: the IMU sits on the table's platform
TEMPERATURE_RANGE = (-60.0, 150.0)  # degC
CHAMBER_RANGE = (-100.0, 250.0)  # degC: what thermal chambers for IMU testing reach, with room to spare
MAX_CHAMBER_RATE = 100.0 / 60.0  # degC/s: 100 degC/min, beyond any chamber's air (a thermal-shock rig's)
MAX_THERMAL_TIME = 86400.0  # s: a time constant of the simulated air or DUT
MAX_CORRELATION_TIME = 1e6  # s
MAX_FULL_SCALE_FORCE = 1000 * u.STANDARD_GRAVITY  # m/s^2: a shock accelerometer's range
MAX_SHAPE = 0.1  # a scale factor's asymmetry or nonlinearity of 10 %: beyond any sensor that is calibrated


@dataclass(frozen=True, eq=False)
class ImuConfig:
    """One IMU on the platform. ``mount`` takes body to platform coordinates;
    ``lever_arm`` is the IMU's position from the axes' intersection in
    platform coordinates, m. ``truth`` holds the simulated unit's errors."""

    name: str
    serial: str
    backend: str
    sample_rate_hz: float
    mount: Rotation
    lever_arm: np.ndarray
    truth: ImuErrorModel | None = None
    temperature: float = 25.0
    temperature_noise: float = 0.0  # K, 1-sigma: the simulated unit's reported temperature about its true one
    model: str = ""
    link: Stim300Link | None = None  # the stim300 backend's serial link


@dataclass(frozen=True, eq=False)
class StationConfig:
    name: str
    site: Site
    table: TableConfig
    imus: tuple[ImuConfig, ...]
    path: str
    text: str
    chamber: ChamberConfig | None = None

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def chain(self) -> AxisChain:
        return AxisChain(self.table.axis_names, np.array([a.axis for a in self.table.axes]), self.site.heading)

    @property
    def simulated(self) -> bool:
        return (self.table.backend == "simulated" and all(i.backend == "simulated" for i in self.imus)
                and (self.chamber is None or self.chamber.backend == "simulated"))

    def imu(self, name: str) -> ImuConfig:
        for imu in self.imus:
            if imu.name == name:
                return imu
        raise KeyError(name)


def load_station(path: str | Path | None = None) -> StationConfig:
    """Read and validate a station file (the built-in simulated station if None)."""
    if path is None:
        text = resources.files("bench.stations").joinpath(BUILTIN_STATION).read_text(encoding="utf-8")
        label = f"<built-in station {BUILTIN_STATION}>"
        root = load_text(text, label)
    else:
        root, text = load_file(path)
        label = str(Path(path).resolve())  # absolute: a run resumed from another folder finds it again
    return parse_station(root, text, label)


def parse_station(root: Node, text: str, label: str) -> StationConfig:
    root.mapping(["station", "description", "site", "table", "imus", "equipment", "ambient", "chamber"],
                 required=["station", "site", "table", "imus"])
    if "equipment" in root:
        _equipment(root["equipment"])
    if "ambient" in root:
        _ambient(root["ambient"])
    site = _site(root["site"], root["table"])
    table = _table(root["table"])
    imu_nodes = root["imus"].seq(min_items=1)
    imus = tuple(_imu(n) for n in imu_nodes)
    seen: dict[str, Node] = {}
    for imu, node in zip(imus, imu_nodes):
        if imu.name in seen:
            raise node["name"].error(f"duplicate IMU name {imu.name!r}")
        seen[imu.name] = node
        if imu.backend == "simulated" and table.backend != "simulated":
            raise node["backend"].error("a simulated IMU rides the simulated table; this station's table is "
                                        f"{table.backend!r} (use a real IMU backend, or the simulated table)")
    chamber = _chamber(root["chamber"]) if "chamber" in root else None
    if chamber is not None and chamber.backend == "simulated" and table.backend != "simulated":
        raise root["chamber"]["backend"].error("the simulated chamber holds the simulated bench; this station's table "
                                               f"is {table.backend!r} (use the f4t backend, or the simulated table)")
    return StationConfig(read_label(root["station"], "the station name"), site, table, imus, label, text, chamber)


def _chamber(node: Node) -> ChamberConfig:
    """The thermal chamber around the table (docs/chamber.md): degC, degC/min in the file; degC, degC/min kept."""
    node.mapping(["backend", "model", "range", "heat_rate", "cool_rate", "safe_setpoint", "simulation", "estimate", "modbus"],
                 required=["backend", "range"])
    backend = node["backend"].choice(CHAMBER_BACKENDS)
    span = node["range"].mapping(["low", "high"], required=["low", "high"])
    low = read_bounded(span["low"], u.TEMPERATURE, *CHAMBER_RANGE, "degC")
    high = read_bounded(span["high"], u.TEMPERATURE, *CHAMBER_RANGE, "degC")
    if high <= low:
        raise span["high"].error(f"the chamber's range must rise: high {span['high'].text()!r} is not above "
                                 f"low {span['low'].text()!r}")
    d = ChamberConfig(backend)

    def rate(key: str, default: float) -> float:  # degC/min
        return 60.0 * _up_to(node[key], u.TEMPERATURE_RATE, MAX_CHAMBER_RATE, "degC/min") if key in node else default

    safe = read_bounded(node["safe_setpoint"], u.TEMPERATURE, low, high, "degC") if "safe_setpoint" in node else None
    if safe is None:
        if not low <= d.safe_setpoint <= high:
            raise node.error(f"the chamber's range does not hold room temperature ({d.safe_setpoint:g} degC): "
                             "give its safe_setpoint, where a run leaves it")
        safe = d.safe_setpoint
    # the simulated chamber's thermal model is its truth; a real one's, its plan's estimates (defaults where not given)
    own, other = ("simulation", "estimate") if backend == "simulated" else ("estimate", "simulation")
    if other in node:
        raise node[other].error(f"a 'simulation' block belongs to the simulated chamber, not {backend!r}" if other == "simulation"
                                else "an 'estimate' block belongs to a real chamber: a simulated one's thermal model is "
                                     "its 'simulation'")
    thermal = _thermal_model(node[own], low, high, safe, start=backend == "simulated") if own in node else ThermalModel(start=safe)
    link = None
    if backend == "f4t":
        if "modbus" not in node:
            raise node.error("an f4t chamber needs a 'modbus' block: host and port of the controller's Modbus TCP")
        link = _f4t(node["modbus"])
    elif "modbus" in node:
        raise node["modbus"].error(f"a 'modbus' block belongs to the f4t backend, not {backend!r}")
    return ChamberConfig(backend, (low, high), rate("heat_rate", d.heat_rate), rate("cool_rate", d.cool_rate), safe,
                         node["model"].text() if "model" in node else "", thermal, link)


def _thermal_model(node: Node, low: float, high: float, safe: float, start: bool) -> ThermalModel:
    """A chamber's thermal model (docs/chamber.md): the air's and the DUT's time constants, its
    self-heating and (a simulated chamber's) the temperature it starts at."""
    node.mapping(["air_time_constant", "dut_time_constant", "self_heating"] + (["start"] if start else []))
    d = ThermalModel()
    return ThermalModel(
        air_tau=_up_to(node["air_time_constant"], u.TIME, MAX_THERMAL_TIME, "s") if "air_time_constant" in node else d.air_tau,
        dut_tau=_up_to(node["dut_time_constant"], u.TIME, MAX_THERMAL_TIME, "s") if "dut_time_constant" in node else d.dut_tau,
        self_heating=read_bounded(node["self_heating"], u.TEMPERATURE, 0.0, 30.0, "K") if "self_heating" in node else d.self_heating,
        start=read_bounded(node["start"], u.TEMPERATURE, low, high, "degC") if "start" in node else safe,
    )


def _f4t(node: Node) -> F4TLink:
    node.mapping(["host", "port", "unit", "timeout", "word_order", "door_input"], required=["host"])
    from drivers.sim.instance import PORT_TOKEN

    d = F4TLink()
    virtual = "port" in node and node["port"].value == PORT_TOKEN  # this user's bench simulate, found when connecting
    return F4TLink(
        host=node["host"].text(),
        port=d.port if virtual or "port" not in node else int(node["port"].number(integer=True, minimum=1, maximum=65535)),
        virtual_bench=virtual,
        unit=int(node["unit"].number(integer=True, minimum=0, maximum=255)) if "unit" in node else d.unit,
        timeout=_positive(node["timeout"], u.TIME) if "timeout" in node else d.timeout,
        word_order=node["word_order"].choice(WORD_ORDERS) if "word_order" in node else d.word_order,
        door_input=int(node["door_input"].number(integer=True, minimum=0, maximum=65535)) if "door_input" in node else d.door_input,
    )


def _equipment(node: Node) -> None:
    """The bench's equipment for the certificate: each ``{role, model, serial,
    calibration_due: YYYY-MM-DD}``; only checked here, the run keeps the text."""
    for item in node.seq():
        item.mapping(["role", "model", "serial", "calibration_due"], required=["role"])
        for key in ("role", "model", "serial"):
            if key in item:
                read_label(item[key], f"the equipment {key}")
        if "calibration_due" in item:
            due = item["calibration_due"]
            try:
                datetime.date.fromisoformat(str(due.value))
            except ValueError:
                raise due.error(f"expected a date YYYY-MM-DD, got {due.text()!r}") from None


def _ambient(node: Node) -> None:
    """The lab's nominal ambient conditions for the certificate (temperature, humidity)."""
    node.mapping(["temperature", "humidity"])
    if "temperature" in node:
        read_bounded(node["temperature"], u.TEMPERATURE, -60.0, 100.0, "degC")
    if "humidity" in node:
        read_bounded(node["humidity"], u.DIMENSIONLESS, 0.0, 1.0, "%")


def _site(node: Node, table: Node) -> Site:
    node.mapping(["latitude", "height"], required=["latitude"])
    latitude = node["latitude"].si(u.ANGLE)  # finite: NaN and infinities are refused by the unit parser
    if abs(latitude) > math.pi / 2:
        raise node["latitude"].error("latitude must lie between -90 deg and 90 deg")
    height = read_bounded(node["height"], u.LENGTH, *HEIGHT_RANGE, "m") if "height" in node else 0.0
    heading = read_bounded(table["heading"], u.ANGLE, -MAX_HEADING, MAX_HEADING, "deg") if "heading" in table else 0.0
    return Site(latitude, height, heading)


def _positive(node: Node, dim: u.Dim) -> float:
    value = node.si(dim)
    if value <= 0:
        raise node.error(f"must be positive, got {node.text()!r}")
    return value


def _up_to(node: Node, dim: u.Dim, high: float, unit: str) -> float:
    """A positive quantity of at most ``high`` (SI), the error in ``unit``."""
    _positive(node, dim)
    return read_bounded(node, dim, 0.0, high, unit)


def _table(node: Node) -> TableConfig:
    node.mapping(
        ["backend", "model", "heading", "axes", "state_rate", "in_position_window", "at_rate_window", "simulation", "modbus"],
        required=["backend", "axes"],
    )
    backend = node["backend"].choice(TABLE_BACKENDS)
    link = None
    if backend == "modbus":
        if "modbus" not in node:
            raise node.error("a modbus table needs a 'modbus' block: transport, host and port (tcp) or device (rtu)")
        link = _modbus(node["modbus"])
    elif "modbus" in node:
        raise node["modbus"].error(f"a 'modbus' block belongs to the modbus backend, not {backend!r}")
    axis_nodes = node["axes"].seq(min_items=1)
    if len(axis_nodes) > 3:
        raise node["axes"].error(f"at most three axes are supported, got {len(axis_nodes)}")
    axes = tuple(_axis(n) for n in axis_nodes)
    names = [a.name for a in axes]
    for i, (a, n) in enumerate(zip(axes, axis_nodes)):
        if names.index(a.name) != i:
            raise n["name"].error(f"duplicate axis name {a.name!r}")
        if i and np.allclose(np.abs(a.axis), np.abs(axes[i - 1].axis)):
            raise n["axis"].error(f"axis {a.name!r} turns about the same line as {axes[i - 1].name!r}; adjacent axes must differ")
    servo = ServoConfig()
    if "simulation" in node:
        sim = node["simulation"].mapping(["servo_frequency", "servo_damping"])
        servo = ServoConfig(
            read_bounded(sim["servo_frequency"], u.FREQUENCY, *SERVO_FREQUENCY_RANGE, "Hz") if "servo_frequency" in sim else servo.frequency_hz,
            sim["servo_damping"].number(minimum=0.05) if "servo_damping" in sim else servo.damping,
        )
        if servo.damping >= 1.0:
            raise sim["servo_damping"].error("the simulated servo must be underdamped: damping below 1")
    return TableConfig(
        backend=backend,
        axes=axes,
        state_rate_hz=_up_to(node["state_rate"], u.FREQUENCY, MAX_STATE_RATE, "Hz") if "state_rate" in node else 100.0,
        in_position_window=(_up_to(node["in_position_window"], u.ANGLE, MAX_WINDOW, "deg")
                            if "in_position_window" in node else math.radians(0.001)),
        at_rate_window=_up_to(node["at_rate_window"], u.RATE, MAX_WINDOW, "deg/s") if "at_rate_window" in node else math.radians(0.01),
        servo=servo,
        model=node["model"].text() if "model" in node else "",
        link=link,
    )


def _whole(node: Node, key: str, default: int, minimum: int) -> int:
    return int(node[key].number(integer=True, minimum=minimum)) if key in node else default


def _modbus(node: Node) -> ModbusLink:
    node.mapping(["transport", "host", "port", "device", "baudrate", "parity", "unit", "timeout", "watchdog", "word_order"],
                 required=["transport"])
    transport = node["transport"].choice(("tcp", "rtu"))
    needed = ("host", "port") if transport == "tcp" else ("device",)
    for key in needed:
        if key not in node:
            raise node.error(f"Modbus {transport.upper()} needs {' and '.join(repr(k) for k in needed)}")
    from drivers.sim.instance import PORT_TOKEN

    d = ModbusLink()
    # `port: virtual-bench`: the user's own running bench simulate, found when connecting
    virtual = "port" in node and node["port"].value == PORT_TOKEN
    # unit ids: 1-247 address a slave on a serial line (0 is broadcast); TCP carries any byte
    unit = int(node["unit"].number(integer=True, minimum=0 if transport == "tcp" else 1,
                                   maximum=255 if transport == "tcp" else 247)) if "unit" in node else d.unit
    return ModbusLink(
        transport=transport,
        host=node["host"].text() if "host" in node else d.host,
        port=d.port if virtual or "port" not in node else int(node["port"].number(integer=True, minimum=1, maximum=65535)),
        device=node["device"].text() if "device" in node else "",
        baudrate=_whole(node, "baudrate", d.baudrate, minimum=1),
        parity=node["parity"].choice(("N", "E", "O")) if "parity" in node else d.parity,
        unit=unit,
        timeout=_positive(node["timeout"], u.TIME) if "timeout" in node else d.timeout,
        watchdog=node["watchdog"].si(u.TIME) if "watchdog" in node else d.watchdog,
        word_order=node["word_order"].choice(WORD_ORDERS) if "word_order" in node else d.word_order,
        virtual_bench=virtual,
    )


def _stim300(node: Node) -> Stim300Link:
    node.mapping(["port", "baudrate", "datagram", "termination", "accelerometer_range", "counter_step"], required=["port"])
    d = Stim300Link(port="")
    datagram = d.datagram
    if "datagram" in node:
        raw = node["datagram"].value
        try:
            datagram = int(raw, 0) if isinstance(raw, str) else int(raw)
        except (TypeError, ValueError):
            datagram = -1
        if datagram not in IDENTIFIERS or isinstance(raw, bool):
            known = ", ".join(f"0x{i:02X}" for i in sorted(IDENTIFIERS))
            raise node["datagram"].error(f"expected a STIM300 normal-mode datagram identifier ({known}), got {raw!r}")
    accel_range = d.accelerometer_range
    if "accelerometer_range" in node:
        g = node["accelerometer_range"].si(u.ACCELERATION) / u.STANDARD_GRAVITY
        accel_range = int(round(g))
        if accel_range not in ACCEL_LSB or abs(g - accel_range) > 1e-6:
            raise node["accelerometer_range"].error(f"expected one of {', '.join(f'{r} g' for r in ACCEL_LSB)}")
    return Stim300Link(
        port=node["port"].text(),
        baudrate=_whole(node, "baudrate", d.baudrate, minimum=1),
        datagram=datagram,
        termination=node["termination"].boolean() if "termination" in node else d.termination,
        accelerometer_range=accel_range,
        counter_step=_whole(node, "counter_step", d.counter_step, minimum=1),
    )


def _axis(node: Node) -> AxisConfig:
    node.mapping(["name", "axis", "range", "rate_limit", "acceleration_limit"], required=["name", "axis", "rate_limit", "acceleration_limit"])
    rng: tuple[float, float] | None = None
    if "range" in node and node["range"].value != "continuous":
        r = node["range"]
        items = r.seq() if r.is_sequence() else []
        if len(items) != 2:
            raise r.error("expected 'continuous' or [min, max] angles such as [-90 deg, 90 deg]")
        lo, hi = (read_bounded(i, u.ANGLE, -MAX_RANGE_ANGLE, MAX_RANGE_ANGLE, "deg") for i in items)
        if not lo < hi:
            raise r.error("the range's minimum must be below its maximum")
        rng = (lo, hi)
    return AxisConfig(
        name=read_identifier(node["name"], "the axis name"),
        axis=tuple(read_axis(node["axis"])),
        range=rng,
        rate_limit=_up_to(node["rate_limit"], u.RATE, MAX_RATE, "deg/s"),
        acceleration_limit=_up_to(node["acceleration_limit"], u.ANGULAR_ACCELERATION, MAX_ACCELERATION, "deg/s^2"),
    )


def _imu(node: Node) -> ImuConfig:
    node.mapping(
        ["name", "serial", "backend", "model", "sample_rate", "mount", "lever_arm", "simulation", "stim300"],
        required=["name", "serial", "backend", "sample_rate"],
    )
    name = read_identifier(node["name"], "the IMU name")
    serial = read_serial(node["serial"], "the serial")
    backend = node["backend"].choice(IMU_BACKENDS)
    sample_rate = _up_to(node["sample_rate"], u.FREQUENCY, MAX_SAMPLE_RATE, "Hz")
    link = None
    if backend == "stim300":
        if "stim300" not in node:
            raise node.error("a stim300 IMU needs a 'stim300' block with at least its serial 'port'")
        link = _stim300(node["stim300"])
        if not any(abs(sample_rate - r) < 1e-9 for r in STIM300_RATES_HZ):
            raise node["sample_rate"].error(f"a STIM300 samples at {', '.join(f'{r:g} Hz' for r in STIM300_RATES_HZ)}")
        needed = layout(link.datagram, link.termination).length * 10 * sample_rate  # 8N1: 10 bits a byte
        if needed > link.baudrate:
            where = node["stim300"]["baudrate"] if "baudrate" in node["stim300"] else node["stim300"]
            raise where.error(f"datagram 0x{link.datagram:02X} at {sample_rate:g} Hz needs {needed:,.0f} bit/s; "
                              f"the baud rate {link.baudrate} is too low (the unit would drop samples)")
    elif "stim300" in node:
        raise node["stim300"].error(f"a 'stim300' block belongs to the stim300 backend, not {backend!r}")
    truth, temperature, temperature_noise = None, 25.0, 0.0
    if backend == "simulated":
        if "simulation" not in node:
            raise node.error("a simulated IMU needs a 'simulation' block with its true error parameters")
        truth, temperature, temperature_noise = _truth(node["simulation"])
    lever = np.zeros(3)
    if "lever_arm" in node:
        items = node["lever_arm"].seq()
        if len(items) != 3:
            raise node["lever_arm"].error("expected three lengths (x, y, z) such as [0 m, 0 m, 0.05 m]")
        lever = np.array([read_bounded(i, u.LENGTH, -MAX_LEVER_ARM, MAX_LEVER_ARM, "m") for i in items])
    return ImuConfig(
        name=name,
        serial=serial,
        backend=backend,
        sample_rate_hz=sample_rate,
        mount=read_rotation(node["mount"]) if "mount" in node else Rotation.identity(),
        lever_arm=lever,
        truth=truth,
        temperature=temperature,
        temperature_noise=temperature_noise,
        model=node["model"].text() if "model" in node else "",
        link=link,
    )


_MISALIGNMENT_KEYS = ("xy", "xz", "yx", "yz", "zx", "zy")
_INDEX = {"x": 0, "y": 1, "z": 2}


def _truth(node: Node) -> tuple[ImuErrorModel, float, float]:
    node.mapping(["temperature", "temperature_noise", "accelerometer", "gyroscope", "thermal"],
                 required=["accelerometer", "gyroscope"])
    accel_k, accel_b, _, accel_s = _triad(node["accelerometer"], u.ACCELERATION, u.ACCEL_NOISE_DENSITY, gyro=False)
    gyro_k, gyro_b, g_sens, gyro_s = _triad(node["gyroscope"], u.RATE, u.GYRO_NOISE_DENSITY, gyro=True)
    temperature = read_bounded(node["temperature"], u.TEMPERATURE, *TEMPERATURE_RANGE, "degC") if "temperature" in node else 25.0
    thermal = _thermal(node["thermal"], temperature) if "thermal" in node else None
    linearity = {f"{triad}_nonlinearity": _linearity(node[key]["linearity"], full_scale)
                 for key, triad, full_scale in (("accelerometer", "accel", (u.ACCELERATION, MAX_FULL_SCALE_FORCE, "g")),
                                                ("gyroscope", "gyro", (u.RATE, MAX_RATE, "deg/s")))
                 if "linearity" in node[key]}
    model = ImuErrorModel(accel_k, accel_b, gyro_k, gyro_b, g_sens, accel_s, gyro_s, thermal, **linearity)
    noise = read_bounded(node["temperature_noise"], u.TEMPERATURE, 0.0, 5.0, "K") if "temperature_noise" in node else 0.0
    return model, temperature, noise


def _linearity(node: Node, full_scale: tuple[u.Dim, float, str]) -> ScaleFactorNonlinearity:
    """A simulated triad's scale-factor asymmetry and nonlinearity (docs/station.md):
    ``full_scale`` and, per axis, ``asymmetry``, ``quadratic``, ``cubic`` (dimensionless)."""
    node.mapping(["full_scale", "asymmetry", "quadratic", "cubic"], required=["full_scale"])
    values = {}
    for key in ("asymmetry", "quadratic", "cubic"):
        if key in node:
            values[key] = read_triple(node[key], u.DIMENSIONLESS)
            if np.any(np.abs(values[key]) > MAX_SHAPE):
                raise node[key].error(f"expected values of at most {MAX_SHAPE * 1e6:,.0f} ppm in size")
    return ScaleFactorNonlinearity(_up_to(node["full_scale"], *full_scale), **values)


def _thermal(node: Node, temperature: float) -> ThermalErrors:
    """How the simulated unit's errors move with its temperature (docs/chamber.md): per triad, ``bias``,
    ``scale_factor`` and ``misalignment`` each a list of one entry per order (1 to 3), about ``reference``
    (default: the unit's ``temperature``)."""
    node.mapping(["reference", "accelerometer", "gyroscope", "hysteresis"])
    reference = (read_bounded(node["reference"], u.TEMPERATURE, *TEMPERATURE_RANGE, "degC")
                 if "reference" in node else temperature)
    hysteresis = {}
    if "hysteresis" in node:  # the biases' thermal hysteresis: its size per axis and its width
        h = node["hysteresis"].mapping(["width", "accelerometer", "gyroscope"], required=["width"])
        hysteresis["hysteresis_width"] = read_bounded(h["width"], u.TEMPERATURE, 0.0, 200.0, "K", above=True)
        for key, triad, dim in (("accelerometer", "accel", u.ACCELERATION), ("gyroscope", "gyro", u.RATE)):
            if key in h:
                hysteresis[f"hysteresis_{triad}"] = read_triple(h[key], dim)
    out = {}
    for key, triad, value_dim in (("accelerometer", "accel", u.ACCELERATION), ("gyroscope", "gyro", u.RATE)):
        matrix, bias = np.zeros((0, 3, 3)), np.zeros((0, 3))
        if key in node:
            t = node[key].mapping(["bias", "scale_factor", "misalignment"])
            orders = max((len(t[f].seq(min_items=1)) for f in ("bias", "scale_factor", "misalignment") if f in t), default=0)
            for f in ("bias", "scale_factor", "misalignment"):
                if f in t and len(t[f].seq()) > 3:
                    raise t[f].error(f"expected one entry per order, 1 to 3; got {len(t[f].seq())}")
            matrix, bias = np.zeros((orders, 3, 3)), np.zeros((orders, 3))
            for j in range(orders):
                if "bias" in t and j < len(t["bias"].seq()):
                    bias[j] = read_triple(t["bias"].seq()[j], u.per_temperature(value_dim, j + 1))
                if "scale_factor" in t and j < len(t["scale_factor"].seq()):
                    matrix[j] += np.diag(read_triple(t["scale_factor"].seq()[j], u.per_temperature(u.DIMENSIONLESS, j + 1)))
                if "misalignment" in t and j < len(t["misalignment"].seq()):
                    for name, value in t["misalignment"].seq()[j].mapping(_MISALIGNMENT_KEYS).items():
                        matrix[j, _INDEX[name[0]], _INDEX[name[1]]] = value.si(u.per_temperature(u.ANGLE, j + 1))
        out[f"{triad}_matrix"], out[f"{triad}_bias"] = matrix, bias
    return ThermalErrors(reference, **out, **hysteresis)


def _triad(node: Node, value_dim: u.Dim, density_dim: u.Dim, gyro: bool):
    fields = ["bias", "scale_factor", "misalignment", "matrix", "bias_instability", "correlation_time", "noise_density",
              "quantisation", "linearity"]
    if gyro:
        fields.append("g_sensitivity")
    node.mapping(fields)
    if "matrix" in node and ("scale_factor" in node or "misalignment" in node):
        raise node["matrix"].error("give either 'matrix' or 'scale_factor'/'misalignment', not both")
    if "matrix" in node:
        k = read_matrix(node["matrix"], u.DIMENSIONLESS)
    else:
        k = np.eye(3)
        if "scale_factor" in node:
            k += np.diag(read_triple(node["scale_factor"], u.DIMENSIONLESS))
        if "misalignment" in node:
            mis = node["misalignment"].mapping(_MISALIGNMENT_KEYS)
            for key, value in mis.items():
                k[_INDEX[key[0]], _INDEX[key[1]]] = value.si(u.ANGLE)
    bias = read_triple(node["bias"], value_dim) if "bias" in node else np.zeros(3)
    g = np.zeros((3, 3))
    if gyro and "g_sensitivity" in node:
        gn = node["g_sensitivity"]
        g = read_matrix(gn, u.G_SENSITIVITY) if gn.is_sequence() and gn.seq() and gn.seq()[0].is_sequence() else np.diag(read_triple(gn, u.G_SENSITIVITY))
    tc = read_triple(node["correlation_time"], u.TIME) if "correlation_time" in node else np.ones(3)
    if np.any(tc <= 0) or np.any(tc > MAX_CORRELATION_TIME):
        raise node["correlation_time"].error(f"correlation times must be positive and at most {MAX_CORRELATION_TIME:g} s")

    def magnitude(key: str, dim: u.Dim) -> np.ndarray:
        if key not in node:
            return np.zeros(3)
        values = read_triple(node[key], dim)
        if np.any(values < 0):
            raise node[key].error(f"a {key.replace('_', ' ')} is a size: zero or positive")
        return values

    stochastic = Stochastic(
        bias_instability=magnitude("bias_instability", value_dim),
        correlation_time=tc,
        noise_density=magnitude("noise_density", density_dim),
        quantisation=magnitude("quantisation", value_dim),
    )
    return k, bias, g, stochastic
