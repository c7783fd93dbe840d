"""``calibration.json``: the design's contract for a DUT's calibration.

```
{"format": "bench-calibration", "version": 1, "dut": ..., "run_id": ..., "software_version": ...,
 "accelerometer": {"bias", "matrix", "bias_sigma", "matrix_sigma"},
 "gyroscope": {"bias", "matrix", "g_sensitivity", "bias_sigma", "matrix_sigma", "g_sensitivity_sigma"}}
```

SI units (m/s^2, rad/s, rad/s per m/s^2); ``matrix`` is K in ``output = K @ true
+ bias (+ G @ specific_force)``. A quantity the data did not determine (the
gyro K from static positions alone) keeps its assumed value (identity) and
has ``null`` sigmas. Files are written atomically: a reader never sees half
a file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from analysis.deterministic import Calibration
from analysis.error_model import ImuErrorModel

FORMAT, VERSION = "bench-calibration", 1


def _list(x):
    return None if x is None else np.asarray(x, dtype=float).tolist()


def calibration_document(cal: Calibration, dut: str, run_id: str, software_version: str) -> dict:
    a, g = cal.accelerometer, cal.gyroscope
    return {
        "format": FORMAT, "version": VERSION, "dut": dut, "run_id": run_id, "software_version": software_version,
        "accelerometer": {"bias": _list(a.bias), "matrix": _list(a.matrix), "bias_sigma": _list(a.bias_sigma),
                          "matrix_sigma": _list(a.matrix_sigma)},
        "gyroscope": {"bias": _list(g.bias), "matrix": _list(g.matrix), "g_sensitivity": _list(g.g_sensitivity),
                      "bias_sigma": _list(g.bias_sigma), "matrix_sigma": _list(g.matrix_sigma),
                      "g_sensitivity_sigma": _list(g.g_sensitivity_sigma)},
    }


def read_calibration(path: str | Path) -> ImuErrorModel:
    """The deterministic model of a calibration.json, for :func:`analysis.error_model.compensate`."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT or doc.get("version", 0) > VERSION:
        raise ValueError(f"{path}: not a {FORMAT} file of version {VERSION} or older")
    return model_from_document(doc)


def model_from_document(doc: dict) -> ImuErrorModel:
    """The deterministic error model a calibration document describes."""
    a, g = doc["accelerometer"], doc["gyroscope"]
    return ImuErrorModel(accel_matrix=a["matrix"], accel_bias=a["bias"], gyro_matrix=g["matrix"], gyro_bias=g["bias"],
                         g_sensitivity=g["g_sensitivity"] if g.get("g_sensitivity") is not None else np.zeros((3, 3)))


def c_header(doc: dict) -> str:
    """A C header with a calibration's matrices and biases, SI, for firmware.

    Compensation: ``f = K_A_INV (a - B_A)``, ``w = K_G_INV (g - B_G - G_SENS f)``."""
    import numpy as np

    a, g = doc["accelerometer"], doc["gyroscope"]
    guard = "BENCH_CALIBRATION_" + "".join(c if c.isalnum() else "_" for c in str(doc["dut"])).upper() + "_H"

    def vec(name, v):
        return f"static const double {name}[3] = {{{', '.join(f'{x:.17g}' for x in v)}}};"

    def mat(name, m):
        rows = ",\n    ".join("{" + ", ".join(f"{x:.17g}" for x in row) + "}" for row in np.asarray(m, dtype=float))
        return f"static const double {name}[3][3] = {{\n    {rows}\n}};"

    gs = g["g_sensitivity"] if g.get("g_sensitivity") is not None else np.zeros((3, 3))
    return "\n".join([
        f"/* IMU calibration of DUT {doc['dut']}, run {doc['run_id']}, bench {doc['software_version']}.",
        " * SI units: specific force m/s^2, angular rate rad/s, body frame.",
        " * Model: a = K_A f + B_A;  g = K_G w + B_G + G_SENS f.",
        " * Compensation: f = K_A_INV (a - B_A);  w = K_G_INV (g - B_G - G_SENS f). */",
        f"#ifndef {guard}", f"#define {guard}", "",
        mat("K_A", a["matrix"]), mat("K_A_INV", np.linalg.inv(a["matrix"])), vec("B_A", a["bias"]), "",
        mat("K_G", g["matrix"]), mat("K_G_INV", np.linalg.inv(g["matrix"])), vec("B_G", g["bias"]), mat("G_SENS", gs), "",
        f"#endif /* {guard} */", "",
    ])
