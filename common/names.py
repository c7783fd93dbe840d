"""Names are data: what a DUT serial, an operator or a file's name may hold.

Serials name folders (``RUN/SERIAL/calibration.json``), so they are
restricted to a set that is a safe file name on every system: letters,
digits, ``.``, ``_`` and ``-``, starting with a letter or digit, at most 64
characters. People's and files' display names (operator, procedure, station,
limits) may hold letters of any script, digits, spaces and ``. , ' _ - + ( ) / : @ #``,
never markup (``< > & "``) or control characters; at most 80 characters.
They are checked before anything moves; HTML output escapes them regardless.

:func:`safe_filename` turns any string (a serial read from an old or hostile
run file) into a name that stays inside its folder.
"""

from __future__ import annotations

import hashlib
import re

from common.errors import BenchError

SERIAL_MAX, LABEL_MAX = 64, 80
# what a run's folder holds besides its DUTs' folders (docs/run-format.md): no serial may take these names
RESERVED = frozenset({"analysis.h5", "records", "report.json", "report.html"})
_SERIAL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_LABEL_CHARS = re.compile(r"[\w .,'+()/:@#-]*")
SERIAL_RULE = f"1 to {SERIAL_MAX} characters: letters, digits, '.', '_' and '-', starting with a letter or digit"
LABEL_RULE = f"1 to {LABEL_MAX} characters: letters, digits, spaces and . , ' _ - + ( ) / : @ #"


class InvalidName(BenchError):
    """A serial or name that breaks the rules; the message says which and why."""


def serial_problem(value: str) -> str | None:
    """Why ``value`` is not a valid DUT serial, or None."""
    if not isinstance(value, str) or not value:
        return f"is empty; a serial is {SERIAL_RULE}"
    if len(value) > SERIAL_MAX:
        return f"is {len(value)} characters long; a serial is {SERIAL_RULE}"
    if value.lower() in RESERVED:
        return f"is reserved: a run's folder holds its {value} (reserved: {', '.join(sorted(RESERVED))})"
    if not _SERIAL.fullmatch(value):
        bad = sorted({c for c in value if not (c.isascii() and (c.isalnum() or c in "._-"))})
        what = f"holds {', '.join(repr(c) for c in bad)}" if bad else "starts with a character other than a letter or digit"
        return f"{what}; a serial is {SERIAL_RULE}"
    return None


def label_problem(value: str) -> str | None:
    """Why ``value`` is not a valid operator, procedure, station or limits name, or None."""
    if not isinstance(value, str) or not value.strip():
        return f"is empty; a name is {LABEL_RULE}"
    if len(value) > LABEL_MAX:
        return f"is {len(value)} characters long; a name is {LABEL_RULE}"
    if not _LABEL_CHARS.fullmatch(value):
        bad = sorted({c for c in value if not _LABEL_CHARS.fullmatch(c)})
        return f"holds {', '.join(repr(c) for c in bad)}; a name is {LABEL_RULE}"
    return None


def _shown(value) -> str:
    text = str(value)
    return repr(text if len(text) <= 40 else text[:40] + "...")


def check_serial(value: str, what: str) -> str:
    problem = serial_problem(value)
    if problem:
        raise InvalidName(f"{what} {_shown(value)} {problem}")
    return value


def check_label(value: str, what: str) -> str:
    problem = label_problem(value)
    if problem:
        raise InvalidName(f"{what} {_shown(value)} {problem}")
    return value


def safe_filename(value: str) -> str:
    """A file name made from ``value``: itself if it is a valid serial, else
    its allowed characters with a short hash of the whole (so two different
    strings never share a file), never ``.``, ``..`` or a path."""
    if serial_problem(value) is None:
        return value
    kept = re.sub(r"[^A-Za-z0-9._-]+", "_", str(value)).strip("._-")[:40] or "unnamed"
    return f"{kept}-{hashlib.sha256(str(value).encode('utf-8', 'surrogatepass')).hexdigest()[:10]}"
