"""``bench spc``: the SPC study of a limits set as one self-contained HTML page.

Renders the study document of :mod:`bench.spc` (``bench-spc`` version 1):
yield, a capability table of every measurement (per group and overall,
with confidence intervals), and individuals / moving-range charts of the
measurements asked for (:func:`reports.figures.control_chart`), as PNG data
URIs so the page reads offline. Autoescaped Jinja2: names are data, never
markup.
"""

from __future__ import annotations

import base64

import jinja2

from reports import figures

SHOWN_CAPABILITY = 1.33  # a Cpk whose interval reaches below this is marked: the usual minimum for a capable process


def charted(doc: dict, limit: int = 12) -> list[dict]:
    """The measurements to chart when none were named: those with a run rule
    signal or a Cpk interval below SHOWN_CAPABILITY, most signals first, at most ``limit``."""
    def signals(m):
        return sum(len(v) for g in m["groups"].values() if g["chart"] for v in g["chart"]["signals"].values())

    def weak(m):
        return any(g["capability"]["cpk_interval"] and g["capability"]["cpk_interval"][0] < SHOWN_CAPABILITY
                   for g in m["groups"].values())

    chosen = [m for m in doc["measurements"] if signals(m) or weak(m)]
    return sorted(chosen, key=lambda m: -signals(m))[:limit]


def render(doc: dict, charts: list[dict]) -> str:
    """The HTML page of study ``doc`` with the charts of ``charts`` (measurements of it)."""
    env = jinja2.Environment(loader=jinja2.PackageLoader("reports", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined)
    images = figures.draw([(figures.control_chart, m) for m in charts])
    shown = [{"name": m["name"], "data": "data:image/png;base64," + base64.b64encode(png).decode("ascii"),
              "signals": {key: g["chart"]["signals"] for key, g in m["groups"].items() if g["chart"]},
              "points": {key: g["points"] for key, g in m["groups"].items()}}
             for m, png in zip(charts, images)]
    return env.get_template("spc.html.j2").render(doc=doc, charts=shown, fmt=_fmt, interval=_interval,
                                                  capable=SHOWN_CAPABILITY)


def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}g}"


def _interval(pair) -> str:
    return "-" if pair is None else f"[{pair[0]:.3g}, {pair[1]:.3g}]"
