"""``bench report``: one self-contained HTML file per run, plus ``report.json``.

Plots are PNGs embedded as data URIs, so the file reads offline and prints;
the HTML comes from a Jinja2 template (``reports/templates/report.html.j2``).
"""

from __future__ import annotations

import base64
import json
import os
import tempfile
from pathlib import Path

import jinja2
import numpy as np

from analysis.error_model import compensate
from bench.runstore import read_analysis, read_analysis_tables
from reports import figures
from reports.acceptance import AcceptanceRecord
from reports.calibration_file import c_header, model_from_document

_D, _G0 = np.pi / 180.0, 9.80665


def _fmt(x) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    return f"{x:.5g}"


def _image(png: bytes, alt: str) -> dict:
    return {"data": base64.b64encode(png).decode("ascii"), "alt": alt}


def _matrix_text(name: str, m, factor: float = 1.0) -> str:
    rows = ["  [" + ", ".join(f"{v * factor: .9f}" for v in row) + "]" for row in np.asarray(m)]
    return f"{name} =\n" + "\n".join(rows)


def _calibration_section(path, imu: str, out_dir: Path, serial: str) -> dict:
    attrs = read_analysis(path, "calibration").get(imu)
    if not attrs:
        return {}
    doc = json.loads(attrs["calibration_json"])
    tables = read_analysis_tables(path, "calibration", imu)
    a, g = doc["accelerometer"], doc["gyroscope"]
    model = model_from_document(doc)
    omega, force = compensate(model, tables["gyro"], tables["accel"])
    steps = {**tables, "kind": [k.decode() if isinstance(k, bytes) else str(k) for k in tables["kind"]]}
    blocks = [
        {"title": "Accelerometer", "text": _matrix_text("K_a", a["matrix"]) + "\n" + f"b_a = {np.round(np.asarray(a['bias']), 9).tolist()} m/s^2"},
        {"title": "Gyroscope", "text": _matrix_text("K_g", g["matrix"]) + "\n" + f"b_g = {np.round(np.asarray(g['bias']), 12).tolist()} rad/s\n"
         + _matrix_text("G (rad/s per m/s^2)", model.g_sensitivity)},
    ]
    header = out_dir / serial / "calibration.h"
    header.parent.mkdir(parents=True, exist_ok=True)
    header.write_text(c_header(doc))
    return {
        "calibration": blocks,
        "calibration_path": str(out_dir / serial / "calibration.json"),
        "header_path": str(header),
        "calibration_images": [_image(figures.step_errors(steps, omega, force), "step errors raw and compensated"),
                               _image(figures.residual_bars(attrs), "residuals before and after compensation")],
    }


def _noise_section(path, imu: str) -> dict:
    attrs = read_analysis(path, "noise").get(imu)
    if not attrs:
        return {}
    doc = json.loads(attrs["noise_json"])
    tables = read_analysis_tables(path, "noise", imu)
    channels = doc["channels"]
    tables_out = []
    for triad, title in (("gyro", "Gyroscopes"), ("accel", "Accelerometers")):
        names = [n for n in channels if n.startswith(triad)]
        rows = []
        for term, first in channels[names[0]]["summary"].items():
            cells = []
            for n in names:
                t = channels[n]["summary"][term]
                cells.append(_fmt(t["value"]) + (f" ± {t['sigma']:.2g}" if t["sigma"] else ""))
            rows.append({"term": term, "cells": cells, "unit": first["unit"]})
        rows.append({"term": "tau from autocorrelation", "cells": [_fmt(channels[n]["correlation_time_acf_s"]) for n in names], "unit": "s"})
        rows.append({"term": "Kalman convergence", "cells": [_fmt(channels[n]["kalman_convergence_s"]) for n in names], "unit": "s"})
        tables_out.append({"title": title, "channels": names, "rows": rows})
    images = [_image(figures.allan(tables, channels, t), f"{t} Allan deviation") for t in ("gyro", "accel")]
    images += [_image(figures.kalman(tables, t), f"{t} Kalman bias estimate") for t in ("gyro", "accel")]
    return {"noise": tables_out, "noise_images": images}


def write_report(path, record: AcceptanceRecord, out_dir: Path) -> Path:
    """Render the HTML report for ``record`` (of the run at ``path``) into ``out_dir/report.html``."""
    env = jinja2.Environment(loader=jinja2.PackageLoader("reports", "templates"), autoescape=jinja2.select_autoescape(["html"]))
    sections = {d.imu: {**_calibration_section(path, d.imu, out_dir, d.serial), **_noise_section(path, d.imu)} for d in record.duts}
    html = env.get_template("report.html.j2").render(record=record, sections=sections, fmt=_fmt)
    target = out_dir / "report.html"
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".report.html.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(html)
    os.replace(tmp, target)
    return target
