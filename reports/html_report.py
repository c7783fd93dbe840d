"""``bench report``: one self-contained HTML certificate per acceptance record.

Plots are PNGs embedded as data URIs, so the file reads offline and prints;
the HTML comes from a Jinja2 template (``reports/templates/report.html.j2``)
with autoescaping on for every value: serials, names and reasons are data,
never markup. The calibration is shown in the same units as the pass/fail
table (the limits file's where it names one), with the SI matrices for
firmware alongside.
"""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import jinja2
import numpy as np
import yaml

from analysis.error_model import compensate
from common import units as u
from common.files import write_text_atomic
from common.names import safe_filename
from reports import figures
from reports.acceptance import AcceptanceRecord
from reports.calibration_file import model_from_document, session_notes, thermal_notes
from reports.measurements import GROUPS
from reports.noise_summary import LEGEND as NOISE_LEGEND, cell_text
from reports.run_results import RunResults

# the calibration table's groups, shown in the limits' unit for the group, else the group's own display unit
_TABLE_GROUPS = ("accel.bias", "gyro.bias", "accel.scale_factor", "gyro.scale_factor", "accel.misalignment",
                 "gyro.misalignment", "gyro.g_sensitivity", "accel.scale_factor_asymmetry", "accel.scale_factor_nonlinearity",
                 "gyro.scale_factor_asymmetry", "gyro.scale_factor_nonlinearity")


def _fmt(x) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    return f"{x:.5g}"


class _Figures:
    """The report's figures, asked for while its sections are built and drawn
    together at the end (:func:`reports.figures.draw`, on two cores)."""

    def __init__(self):
        self.jobs: list[tuple] = []
        self.images: list[dict] = []

    def image(self, alt: str, function, *args) -> dict:
        """The image the template shows, its data filled in by :meth:`draw`."""
        self.jobs.append((function, *args))
        self.images.append({"data": "", "alt": alt})
        return self.images[-1]

    def draw(self) -> None:
        for image, png in zip(self.images, figures.draw(self.jobs)):
            image["data"] = base64.b64encode(png).decode("ascii")


def _matrix_text(name: str, m, factor: float = 1.0) -> str:
    rows = ["  [" + ", ".join(f"{v * factor: .9f}" for v in row) + "]" for row in np.asarray(m, dtype=float)]
    return f"{name} =\n" + "\n".join(rows)


def _units(record: AcceptanceRecord) -> dict[str, tuple[str, float]]:
    """group -> (unit, SI per unit): the limits' unit for the group, else the default."""
    out = {g: (GROUPS[g].unit, u.parse_any(f"1 {GROUPS[g].unit}").value) for g in _TABLE_GROUPS}
    for d in record.duts:
        for m in d.measurements:
            group = m.name.rsplit(".", 1)[0]
            if group in out and m.unit:
                out[group] = (m.unit, u.parse_any(f"1 {m.unit}").value)
    return out


def _cell(value, sigma, factor: float, offset: float = 0.0) -> str:
    if value is None or sigma is None:
        return "not estimated"
    return f"{(value - offset) / factor:.5g} ± {sigma / factor:.2g}"


def _calibration_table(doc: dict, units: dict) -> list[dict]:
    """Per triad, one row per sensor axis in the field's units: the bias, the
    row of K (scale factor on the diagonal, misalignments off it) and, for the
    gyroscope, the g-sensitivity; ``not estimated`` where the data did not determine it."""
    out = []
    for triad, key in (("accel", "accelerometer"), ("gyro", "gyroscope")):
        t = doc[key]
        k, ks = t["matrix"], t.get("matrix_sigma")
        g, gs = t.get("g_sensitivity"), t.get("g_sensitivity_sigma")
        bias_sigma = t.get("bias_sigma") or [None] * 3

        def at(m, i, j):
            return None if m is None or m[i] is None else m[i][j]

        sf, mis = units[f"{triad}.scale_factor"], units[f"{triad}.misalignment"]
        heads = [f"bias ({units[f'{triad}.bias'][0]})", "K: x", "K: y", "K: z"]
        rows = []
        for i, ax in enumerate("xyz"):
            cells = [_cell(t["bias"][i], bias_sigma[i], units[f"{triad}.bias"][1])]
            for j in range(3):
                cells.append(_cell(at(k, i, j), at(ks, i, j), sf[1], offset=1.0) if i == j else _cell(at(k, i, j), at(ks, i, j), mis[1]))
            if triad == "gyro":
                cells.append(_cell(at(g, i, i), at(gs, i, i), units["gyro.g_sensitivity"][1]))
            rows.append([ax, *cells])
        if triad == "gyro":
            heads.append(f"g-sensitivity ({units['gyro.g_sensitivity'][0]})")
        out.append({"title": key.capitalize(), "heads": heads, "rows": rows,
                    "note": f"K: scale factor on the diagonal in {sf[0]}, misalignments off it in {mis[0]}; ± one standard uncertainty"})
    linearity = doc.get("linearity")
    if linearity:
        rows = []
        for triad, key in (("accel", "accelerometer"), ("gyro", "gyroscope")):
            block, asym, nl = linearity[key], units[f"{triad}.scale_factor_asymmetry"], units[f"{triad}.scale_factor_nonlinearity"]
            scale = ("g", u.STANDARD_GRAVITY) if triad == "accel" else ("deg/s", u.DEGREE)
            for i, ax in enumerate("xyz"):
                full = block["full_scale"][i]
                rows.append([f"{triad} {ax}", _cell(block["asymmetry"][i], block["asymmetry_sigma"][i], asym[1]),
                             _cell(block["nonlinearity"][i], block["nonlinearity_sigma"][i], nl[1]),
                             "-" if full is None else f"{full / scale[1]:.4g} {scale[0]}"])
        out.append({"title": "Scale factor linearity (IEEE Std 952 / 1293)",
                    "heads": [f"asymmetry ({asym[0]})", f"nonlinearity ({nl[0]} of full scale)", "full scale tested"],
                    "rows": rows, "note": "asymmetry: (SF+ - SF-) / mean; nonlinearity: the largest deviation from the "
                                          "least-squares straight line; ± one standard uncertainty; not compensated"})
    return out


def _calibration_section(run: RunResults, imu: str, serial: str, units: dict, figs: _Figures) -> dict:
    attrs = run.analyses.get("calibration", {}).get(imu)
    if not attrs:
        return {}
    doc = json.loads(attrs["calibration_json"])
    tables = run.tables["calibration"][imu]
    a, g = doc["accelerometer"], doc["gyroscope"]
    model = model_from_document(doc)
    omega, force = compensate(model, tables["gyro"], tables["accel"], tables.get("temperature"))  # at each step's temperature
    steps = {**tables, "kind": [k.decode() if isinstance(k, bytes) else str(k) for k in tables["kind"]]}
    si = [
        {"title": "Accelerometer (SI)", "text": _matrix_text("K_a", a["matrix"]) + "\n" + f"b_a = {np.round(np.asarray(a['bias']), 9).tolist()} m/s^2"},
        {"title": "Gyroscope (SI)", "text": _matrix_text("K_g", g["matrix"]) + "\n" + f"b_g = {np.round(np.asarray(g['bias']), 12).tolist()} rad/s\n"
         + _matrix_text("G (rad/s per m/s^2)", model.g_sensitivity)},
    ]
    folder = run.folder / safe_filename(serial)
    header = folder / "calibration.h"
    return {
        "calibration_table": _calibration_table(doc, units),
        "calibration_notes": session_notes(doc) + thermal_notes(doc.get("thermal") if doc.get("version", 1) >= 2 else None),
        "calibration_si": si,
        "calibration_path": str(folder / "calibration.json"),
        "header_path": str(header) if header.exists() else "",
        "calibration_images": [figs.image("step errors raw and compensated", figures.step_errors, steps, omega, force),
                               figs.image("residuals before and after compensation", figures.residual_bars, dict(attrs))],
    }


def _noise_section(run: RunResults, imu: str, figs: _Figures) -> dict:
    attrs = run.analyses.get("noise", {}).get(imu)
    if not attrs:
        return {}
    doc = json.loads(attrs["noise_json"])
    if doc.get("version", 1) < 2:  # terms as bare numbers, sigmas that did not hold: not shown as results
        return {"noise_note": "The stored noise analysis was made by an older version; run bench noise RUN.h5 again."}
    tables = run.tables["noise"][imu]
    channels = doc["channels"]
    tables_out = []
    for triad, title in (("gyro", "Gyroscopes"), ("accel", "Accelerometers")):
        names = [n for n in channels if n.startswith(triad)]
        rows = []
        for term, first in channels[names[0]]["summary"].items():
            cells = []
            for n in names:
                t = channels[n]["summary"][term]
                cells.append(cell_text(t))
            rows.append({"term": term, "cells": cells, "unit": first["unit"]})
        rows.append({"term": "tau from autocorrelation", "cells": [_fmt(channels[n]["correlation_time_acf_s"]) for n in names], "unit": "s"})
        rows.append({"term": "Kalman convergence", "cells": [_fmt(channels[n]["kalman_convergence_s"]) for n in names], "unit": "s"})
        rows.append({"term": "fit chi2 / dof", "cells": [f"{channels[n]['fit']['chi2']:.1f} / {channels[n]['fit']['dof']}"
                                                           for n in names], "unit": ""})
        tables_out.append({"title": title, "channels": names, "rows": rows})
    images = [figs.image(f"{t} Allan deviation", figures.allan, tables, channels, t) for t in ("gyro", "accel")]
    images += [figs.image(f"{t} Kalman bias estimate", figures.kalman, tables, t) for t in ("gyro", "accel")]
    return {"noise": tables_out, "noise_images": images, "noise_legend": NOISE_LEGEND}


def _conditions(run: RunResults) -> dict:
    """What the run file tells of the bench and the DUTs' conditions: the site,
    the table model, each IMU's model and mean reported temperature (the only
    ambient reading a run holds), and the station file's equipment list."""
    site = run.site
    imus = {name: {k: attrs.get(k, "") for k in ("model", "backend", "sample_rate_hz")} for name, attrs in run.imus.items()}
    for imu, mean in run.temperatures.items():
        if imu in imus:
            imus[imu]["temperature_degC"] = mean
    equipment, ambient = _station_extras(run.station_text, str(run.attrs.get("started_utc", "")))
    return {
        "site": None if site.get("known", True) is False else {  # an imported recording's site may not be given
            "latitude_deg": math.degrees(float(site["latitude_rad"])), "height_m": float(site["height_m"]),
            "gravity_m_s2": float(site["gravity_m_s2"])},
        "table_model": str(run.table.get("model", "")), "imus": imus, "equipment": equipment, "ambient": ambient,
    }


def _station_extras(station_text: str, on: str) -> tuple[list[dict], dict]:
    """The station file's ``equipment`` list (with whether each calibration was
    due before ``on``, an ISO date) and nominal ``ambient`` conditions, as text."""
    try:
        doc = yaml.safe_load(station_text)
    except yaml.YAMLError:
        return [], {}
    doc = doc if isinstance(doc, dict) else {}
    items = doc.get("equipment") if isinstance(doc.get("equipment"), list) else []
    equipment = []
    for e in (e for e in items if isinstance(e, dict)):
        due = str(e.get("calibration_due", ""))
        equipment.append({"role": str(e.get("role", "equipment")),
                          "description": ", ".join(f"{k} {e[k]}" for k in ("model", "serial") if e.get(k)),
                          "calibration_due": due, "overdue": bool(due) and due < on[:10]})
    ambient = doc.get("ambient") if isinstance(doc.get("ambient"), dict) else {}
    return equipment, {str(k): str(v) for k, v in ambient.items()}


def render(run: RunResults, record: AcceptanceRecord) -> str:
    """The HTML certificate of ``record`` (of ``run``)."""
    env = jinja2.Environment(loader=jinja2.PackageLoader("reports", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    units = _units(record)
    figs = _Figures()
    sections = {d.imu: {**_calibration_section(run, d.imu, d.serial, units, figs), **_noise_section(run, d.imu, figs)}
                for d in record.duts}
    figs.draw()
    return env.get_template("report.html.j2").render(record=record, sections=sections, fmt=_fmt,
                                                     conditions=_conditions(run))


def write_report(run: RunResults, record: AcceptanceRecord, out_dir: Path, record_copy: Path | None = None) -> Path:
    """Render the record's certificate to ``out_dir/report.html`` (the current
    one) and, if given, to ``record_copy`` (kept with the record)."""
    html = render(run, record)
    if record_copy is not None:
        write_text_atomic(record_copy, html)
    return write_text_atomic(Path(out_dir) / "report.html", html)
