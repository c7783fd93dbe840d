"""STIM300 normal-mode datagrams: layouts, CRC, vectorised encode and decode.

The layouts follow Safran Sensing's datasheet TS1524 as ``docs/stim300.md``
documents them: an identifier byte, then per cluster (gyro, accelerometer,
inclinometer) three 24-bit big-endian two's-complement values and a status
byte, optionally the temperatures of every present cluster (three 16-bit
values and a status byte each) and an AUX input (24 bits and a status byte),
then an 8-bit counter, a 16-bit latency (us) and a CRC-32 over everything
before it padded with 0x00 to a multiple of 4 bytes; optionally CR LF.

Pure functions and a :class:`StreamParser` that finds datagrams in a byte
stream, checks their CRCs in blocks and resynchronises after garbage. Values
are decoded to the datasheet's units: deg/s, g, degC, V, us.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

GYRO_LSB = 2.0 ** -14  # deg/s, angular-rate output
ACCEL_LSB = {5: 2.0 ** -20, 10: 2.0 ** -19, 30: 2.0 ** -18, 80: 2.0 ** -16}  # g, by range in g
INCL_LSB = 2.0 ** -22  # g
TEMPERATURE_LSB = 2.0 ** -8  # degC
AUX_LSB = 5.0 / 2 ** 24  # V
INT24 = (-(2 ** 23), 2 ** 23 - 1)

# identifier -> (accelerometer, inclinometer, temperatures, aux)
IDENTIFIERS: dict[int, tuple[bool, bool, bool, bool]] = {
    0x90: (False, False, False, False),
    0x91: (True, False, False, False),
    0x92: (False, True, False, False),
    0x93: (True, True, False, False),
    0x94: (False, False, True, False),
    0xA4: (False, False, True, False),  # as 0x94: see docs/stim300.md
    0xA5: (True, False, True, False),
    0xA6: (False, True, True, False),
    0xA7: (True, True, True, False),
    0x98: (False, False, False, True),
    0x99: (True, False, False, True),
    0x9A: (False, True, False, True),
    0x9B: (True, True, False, True),
    0x9C: (False, False, True, True),
    0xAD: (True, False, True, True),
    0xAE: (False, True, True, True),
    0xAF: (True, True, True, True),
}


class StatusBit:
    """Bits of every status byte (one per cluster, and per temperature triple)."""

    X, Y, Z = 0x01, 0x02, 0x04
    CHANNEL_ERROR = 0x08
    OVERLOAD = 0x10
    OUTSIDE_OPERATING_CONDITIONS = 0x20
    STARTUP = 0x40
    SYSTEM_INTEGRITY = 0x80


@dataclass(frozen=True)
class Layout:
    """Byte offsets of one datagram type. ``clusters`` are the 24-bit triples
    in order (``gyro``, ``accel``, ``incl``), ``temperatures`` the 16-bit
    triples (the same clusters' temperatures), each followed by a status byte."""

    ident: int
    termination: bool
    clusters: tuple[str, ...]
    temperatures: tuple[str, ...]
    aux: bool
    offsets: dict[str, int] = field(repr=False)
    pre_crc: int  # bytes from the identifier through the latency
    crc_bytes: int  # pre_crc plus the 0x00 dummy bytes the CRC runs over

    @property
    def length(self) -> int:
        """Bytes on the wire."""
        return self.pre_crc + 4 + (2 if self.termination else 0)

    @property
    def dummy_bytes(self) -> int:
        return self.crc_bytes - self.pre_crc


def layout(ident: int, termination: bool = False) -> Layout:
    """The layout of datagram ``ident`` (e.g. 0x93), with or without CR LF."""
    if ident not in IDENTIFIERS:
        known = ", ".join(f"0x{i:02X}" for i in sorted(IDENTIFIERS))
        raise ValueError(f"unknown STIM300 datagram identifier 0x{ident:02X} (known: {known})")
    accel, incl, temperature, aux = IDENTIFIERS[ident]
    clusters = ("gyro",) + (("accel",) if accel else ()) + (("incl",) if incl else ())
    offsets, at = {}, 1
    for c in clusters:
        offsets[c], offsets[c + "_status"] = at, at + 9
        at += 10
    temperatures = clusters if temperature else ()
    for c in temperatures:
        offsets[c + "_temperature"], offsets[c + "_temperature_status"] = at, at + 6
        at += 7
    if aux:
        offsets["aux"], offsets["aux_status"] = at, at + 3
        at += 4
    offsets["counter"], offsets["latency"] = at, at + 1
    pre = at + 3
    offsets["crc"] = pre
    return Layout(ident, termination, clusters, temperatures, aux, offsets, pre, -(-pre // 4) * 4)


# -- CRC-32/MPEG-2 ---------------------------------------------------------------------------------


def _crc_table() -> np.ndarray:
    table = np.zeros(256, np.uint32)
    for i in range(256):
        c = i << 24
        for _ in range(8):
            c = ((c << 1) ^ 0x04C11DB7) if c & 0x80000000 else (c << 1)
        table[i] = c & 0xFFFFFFFF
    return table


_CRC_TABLE = _crc_table()
_i = np.arange(65536, dtype=np.uint32)
# two bytes at a time: the CRC register after shifting in the 16 bits of index i
_CRC_TABLE16 = _CRC_TABLE[(_CRC_TABLE[_i >> np.uint32(8)] >> np.uint32(24)) ^ (_i & np.uint32(0xFF))] ^ (
    _CRC_TABLE[_i >> np.uint32(8)] << np.uint32(8))
del _i


def crc32(rows: np.ndarray) -> np.ndarray:
    """CRC-32 (polynomial 0x04C11DB7, initial 0xFFFFFFFF, not reflected, no
    final XOR) of every row of ``rows`` (n, m) uint8, as (n,) uint32. Rows are
    processed together, two byte columns at a time (a 64 Ki-entry table)."""
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    crc = np.full(rows.shape[0], 0xFFFFFFFF, np.uint32)
    even = rows.shape[1] // 2 * 2
    words = rows[:, :even].copy().view(">u2") if even else np.empty((rows.shape[0], 0), ">u2")
    for j in range(words.shape[1]):
        crc = (crc << np.uint32(16)) ^ _CRC_TABLE16[(crc >> np.uint32(16)) ^ words[:, j]]
    if even < rows.shape[1]:
        crc = (crc << np.uint32(8)) ^ _CRC_TABLE[(crc >> np.uint32(24)) ^ rows[:, -1]]
    return crc


def crc32_bytes(data: bytes) -> int:
    return int(crc32(np.frombuffer(data, np.uint8)[None, :])[0])


def _crc_input(lay: Layout, rows: np.ndarray) -> np.ndarray:
    padded = np.zeros((rows.shape[0], lay.crc_bytes), np.uint8)
    padded[:, :lay.pre_crc] = rows[:, :lay.pre_crc]
    return padded


# -- decoding -------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Datagrams:
    """Decoded datagrams, in the datasheet's units. ``values[c]`` (n, 3) for
    ``c`` in the layout's clusters (deg/s for ``gyro``, g for ``accel`` and
    ``incl``), ``status[c]`` (n,) uint8; ``temperature[c]`` (n, 3) degC and
    ``temperature_status[c]``; ``aux`` (n,) V; ``counter`` (n,) uint8;
    ``latency_us`` (n,) uint16."""

    values: dict[str, np.ndarray]
    status: dict[str, np.ndarray]
    temperature: dict[str, np.ndarray]
    temperature_status: dict[str, np.ndarray]
    aux: np.ndarray | None
    counter: np.ndarray
    latency_us: np.ndarray

    def __len__(self) -> int:
        return len(self.counter)


def _int24(rows: np.ndarray, at: int) -> np.ndarray:
    v = (rows[:, at].astype(np.int32) << 16) | (rows[:, at + 1].astype(np.int32) << 8) | rows[:, at + 2]
    return v - ((v & 0x800000) << 1)


def _triple24(rows: np.ndarray, at: int) -> np.ndarray:
    return np.column_stack([_int24(rows, at + 3 * k) for k in range(3)])


def _uint16(rows: np.ndarray, at: int) -> np.ndarray:
    return (rows[:, at].astype(np.uint16) << 8) | rows[:, at + 1]


def decode(lay: Layout, rows: np.ndarray, accel_range_g: int = 10) -> Datagrams:
    """Decode validated datagrams ``rows`` (n, lay.length) uint8."""
    o = lay.offsets
    scale = {"gyro": GYRO_LSB, "accel": ACCEL_LSB[accel_range_g], "incl": INCL_LSB}
    values = {c: _triple24(rows, o[c]) * scale[c] for c in lay.clusters}
    status = {c: rows[:, o[c + "_status"]].copy() for c in lay.clusters}
    temperature = {
        c: np.column_stack([_uint16(rows, o[c + "_temperature"] + 2 * k).view(np.int16) for k in range(3)]) * TEMPERATURE_LSB
        for c in lay.temperatures
    }
    temperature_status = {c: rows[:, o[c + "_temperature_status"]].copy() for c in lay.temperatures}
    aux = _int24(rows, o["aux"]) * AUX_LSB if lay.aux else None
    return Datagrams(values, status, temperature, temperature_status, aux, rows[:, o["counter"]].copy(),
                     _uint16(rows, o["latency"]))


# -- encoding (the simulated STIM300 and the tests) ---------------------------------------------------


def _put_int24(rows: np.ndarray, at: int, values: np.ndarray) -> None:
    v = np.clip(np.round(values), *INT24).astype(np.int64) & 0xFFFFFF
    rows[:, at], rows[:, at + 1], rows[:, at + 2] = v >> 16, (v >> 8) & 0xFF, v & 0xFF


def encode(lay: Layout, counter: np.ndarray, latency_us: np.ndarray, values: dict[str, np.ndarray],
           status: dict[str, np.ndarray] | None = None, temperature: dict[str, np.ndarray] | None = None,
           aux: np.ndarray | None = None, accel_range_g: int = 10) -> np.ndarray:
    """Datagrams (n, lay.length) uint8 from values in the datasheet's units;
    outputs beyond the 24-bit range saturate, as the sensor's do."""
    n = len(counter)
    rows = np.zeros((n, lay.length), np.uint8)
    o = lay.offsets
    rows[:, 0] = lay.ident
    scale = {"gyro": GYRO_LSB, "accel": ACCEL_LSB[accel_range_g], "incl": INCL_LSB}
    for c in lay.clusters:
        v = np.asarray(values[c], float).reshape(n, 3) / scale[c]
        for k in range(3):
            _put_int24(rows, o[c] + 3 * k, v[:, k])
        if status is not None and c in status:
            rows[:, o[c + "_status"]] = status[c]
    for c in lay.temperatures:
        t = np.zeros((n, 3)) if temperature is None else np.asarray(temperature[c], float).reshape(n, 3)
        raw = np.clip(np.round(t / TEMPERATURE_LSB), -32768, 32767).astype(np.int16).view(np.uint16)
        for k in range(3):
            rows[:, o[c + "_temperature"] + 2 * k] = raw[:, k] >> 8
            rows[:, o[c + "_temperature"] + 2 * k + 1] = raw[:, k] & 0xFF
    if lay.aux:
        _put_int24(rows, o["aux"], (np.zeros(n) if aux is None else np.asarray(aux, float)) / AUX_LSB)
    rows[:, o["counter"]] = np.asarray(counter) & 0xFF
    lat = np.clip(np.asarray(latency_us), 0, 0xFFFF).astype(np.uint16)
    rows[:, o["latency"]], rows[:, o["latency"] + 1] = lat >> 8, lat & 0xFF
    crc = crc32(_crc_input(lay, rows))
    for k in range(4):
        rows[:, lay.pre_crc + k] = (crc >> np.uint32(8 * (3 - k))) & 0xFF
    if lay.termination:
        rows[:, -2], rows[:, -1] = 0x0D, 0x0A
    return rows


# -- stream parsing -------------------------------------------------------------------------------


@dataclass
class LinkCounters:
    """What the parser saw on the link, cumulative, counted by stream position
    so that the counts do not depend on how the stream was read.

    ``datagrams`` accepted. Each stretch of bytes between two good datagrams
    is one event: a whole number of datagram lengths is that many corrupted
    datagrams (``crc_errors``); any other length is one loss of sync
    (``resyncs``, however many reads it spanned), ``garbage_bytes`` their
    total length. ``unsynced_bytes`` came before the first good datagram
    (joining a stream mid-datagram is not an error). A stretch still running
    is counted once it is longer than the parser's carry, with the bytes
    that can no longer start a datagram."""

    datagrams: int = 0
    crc_errors: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0
    unsynced_bytes: int = 0


class StreamParser:
    """Finds ``lay``'s datagrams in a byte stream fed in arbitrary pieces.

    Every position holding the identifier is a candidate; candidates' CRCs are
    checked in one vectorised pass, each once (its bytes cannot change), and
    only datagrams whose CRC (and CR LF, when configured) match are returned,
    so no sample with a bad CRC comes out. Bytes after the last good datagram
    are kept, up to ``carry`` datagram lengths, so a datagram split across
    pieces is found whole and a corrupted one is told from lost framing. ``crlf_gaps`` counts stretches
    between datagrams that are exactly CR LF: a unit that terminates its
    datagrams, read as if it did not.
    """

    def __init__(self, lay: Layout, accel_range_g: int = 10, carry: int = 8):
        self.layout = lay
        self.accel_range_g = accel_range_g
        self.crlf_gaps = 0
        self._counts = LinkCounters()
        self._buffer = np.empty(0, np.uint8)
        self._offset = 0  # stream position of _buffer[0]
        self._fed = 0  # stream position after the last byte fed
        self._last_end: int | None = None  # stream position after the last good datagram
        self._unchecked = 0  # stream position of the first candidate start not yet checked
        self._max_carry = carry * lay.length
        self._none = decode(lay, np.empty((0, lay.length), np.uint8), accel_range_g)

    @property
    def counters(self) -> LinkCounters:
        """The counts so far, the stretch still without a datagram included."""
        c = replace(self._counts)
        running = self._fed - (self._last_end or 0)
        if running > self._max_carry:
            certain = running - (self.layout.length - 1)  # bytes too far back to start a datagram still
            if self._last_end is None:
                c.unsynced_bytes += certain
            else:
                c.resyncs += 1
                c.garbage_bytes += certain
        return c

    def feed(self, data: bytes) -> tuple[Datagrams, np.ndarray]:
        """Add bytes; returns the complete good datagrams found and the stream
        position just after each (for arrival-time stamping)."""
        lay = self.layout
        L = lay.length
        buf = np.concatenate([self._buffer, np.frombuffer(data, np.uint8)]) if len(self._buffer) else np.frombuffer(data, np.uint8)
        self._fed += len(data)
        first = max(self._unchecked - self._offset, 0)
        last = len(buf) - L + 1  # the last start with a whole datagram's bytes
        starts = np.flatnonzero(buf[first:max(last, first)] == lay.ident) + first
        self._unchecked = max(self._unchecked, self._offset + last)
        if len(starts):
            rows = np.lib.stride_tricks.sliding_window_view(buf, L)[starts]
            expected = (rows[:, lay.pre_crc].astype(np.uint32) << 24 | rows[:, lay.pre_crc + 1].astype(np.uint32) << 16
                        | rows[:, lay.pre_crc + 2].astype(np.uint32) << 8 | rows[:, lay.pre_crc + 3])
            good = crc32(_crc_input(lay, rows)) == expected
            if lay.termination:
                good &= (rows[:, -2] == 0x0D) & (rows[:, -1] == 0x0A)
            starts, rows = starts[good], rows[good]
            if len(starts) > 1:  # a false match overlapping a true datagram: odds 2^-32 per candidate
                keep = np.concatenate([[True], np.diff(starts) >= L])
                starts, rows = starts[keep], rows[keep]
        end = 0
        if len(starts):
            self._count_gaps(buf, starts)
            end = int(starts[-1]) + L
        if len(buf) - end > self._max_carry:  # keep only what may still begin a datagram
            end = len(buf) - (L - 1)
        self._buffer = buf[end:].copy()
        positions = self._offset + starts + L
        self._offset += end
        self._counts.datagrams += len(starts)
        if not len(starts):
            return self._none, positions
        return decode(lay, np.ascontiguousarray(rows), self.accel_range_g), positions

    def _count_gaps(self, buf: np.ndarray, starts: np.ndarray) -> None:
        """Count the stretches before each good datagram at ``starts`` (indices in ``buf``)."""
        L = self.layout.length
        begin = starts + self._offset  # stream positions
        if self._last_end is None:
            self._counts.unsynced_bytes += int(begin[0])
            previous = np.concatenate([[begin[0]], begin[:-1] + L])
        else:
            previous = np.concatenate([[self._last_end], begin[:-1] + L])
        self._last_end = int(begin[-1]) + L
        gaps = begin - previous
        aligned = gaps % L == 0
        self._counts.crc_errors += int(gaps[aligned].sum() // L)
        torn = gaps[~aligned]
        self._counts.resyncs += len(torn)
        self._counts.garbage_bytes += int(torn.sum())
        two = previous[gaps == 2] - self._offset  # a 2-byte stretch is never cut off: it lies in buf
        self.crlf_gaps += int(((buf[two] == 0x0D) & (buf[two + 1] == 0x0A)).sum())
