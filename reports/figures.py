"""The report's plots, drawn with matplotlib (Agg) and returned as PNG bytes."""

from __future__ import annotations

import io
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np
from matplotlib.figure import Figure  # not pyplot: no backend, no global figure list, 0.2 s less to import

from common import units as u
from common.process import die_with_parent

_D, _G0 = u.DEGREE, u.STANDARD_GRAVITY
_COLORS = ("tab:red", "tab:green", "tab:blue")
_TRIADS = {"accel": ("accelerometer", 1e3 / _G0, "mg"), "gyro": ("gyroscope", 1 / _D, "deg/s")}


# legends stand beside the axes, never on the data (the saved figure grows to hold them)
OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0}


def draw(jobs: list[tuple]) -> list[bytes]:
    """``[function(*args) for function, *args in jobs]``, each a figure of this
    module, on two cores: the second half of the jobs is drawn by a forked
    copy of this process while this one draws the first (matplotlib is
    single-threaded; a fork starts with it imported and costs milliseconds).
    0.6 s of a static run's 1.3 s of figures (measured 2026-12-21,
    docs/simulation.md#speed). Where fork is not safe (not Linux), this
    process may not have children (a daemon) or a single job is asked, all
    are drawn here."""
    here = lambda part: [function(*args) for function, *args in part]  # noqa: E731
    if len(jobs) < 2 or not sys.platform.startswith("linux") or multiprocessing.current_process().daemon:
        return here(jobs)  # a daemonic process (a Dask worker's) may not have children
    half = (len(jobs) + 1) // 2
    try:
        # the drawing process dies with this one (kill -9 included) rather than wait for work forever
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"), initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            later = [pool.submit(*job) for job in jobs[half:]]
            return here(jobs[:half]) + [f.result() for f in later]
    except (OSError, BrokenProcessPool):  # no second process to be had (a process limit, no memory): all here
        return here(jobs)


def _png(fig, title: str = "") -> bytes:
    """The figure as PNG, with margins fixed in inches (room for the tick labels,
    the titles and, on the right, the legends beside the axes) rather than
    found by ``bbox_inches="tight"``, which draws the figure twice: half the
    time of a calibration's report. ``title``: the figure's title, above all its axes."""
    if title:
        fig.suptitle(title)
    width, height = fig.get_size_inches()
    top = 0.65 if title else 0.35
    fig.subplots_adjust(left=0.85 / width, right=1 - 1.5 / width, bottom=0.55 / height, top=1 - top / height)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def step_errors(steps: dict, omega: np.ndarray, force: np.ndarray) -> bytes:
    """Per step: |mean output - reference| raw and after compensation, per axis, log scale."""
    fig = Figure(figsize=(9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    idx = np.arange(len(steps["time"]))
    dynamic = np.array([k == "dynamic" for k in steps["kind"]])
    for ax, (triad, raw, ref, comp) in zip(axes, (("accel", steps["accel"], steps["force_ref"], force),
                                                   ("gyro", steps["gyro"], steps["omega_ref"], omega))):
        name, factor, unit = _TRIADS[triad]
        for i, color in enumerate(_COLORS):
            ax.semilogy(idx, np.abs(raw[:, i] - ref[:, i]) * factor, "o", ms=3, color=color, alpha=0.45,
                        label=f"{'xyz'[i]} raw")
            ax.semilogy(idx, np.maximum(np.abs(comp[:, i] - ref[:, i]) * factor, 1e-9), "s", ms=3, color=color,
                        label=f"{'xyz'[i]} compensated")
        if dynamic.any():
            ax.axvspan(idx[dynamic][0] - 0.5, idx[dynamic][-1] + 0.5, color="0.93", zorder=0)
        ax.set_ylabel(f"|{name} error| ({unit})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, **OUTSIDE)
    axes[1].set_xlabel("step (static positions, then rate plateaus shaded)")
    return _png(fig, "Step means against the reference: raw and compensated")


def residual_bars(residuals: dict) -> bytes:
    fig = Figure(figsize=(9, 3))
    axes = fig.subplots(1, 2)
    for ax, triad in zip(axes, ("accel", "gyro")):
        name, factor, unit = _TRIADS[triad]
        before = np.asarray(residuals[f"{triad}_residual_before"]) * factor
        after = np.asarray(residuals[f"{triad}_residual_after"]) * factor
        x = np.arange(3)
        ax.bar(x - 0.2, before, 0.4, label="raw", color="0.6")
        ax.bar(x + 0.2, after, 0.4, label="compensated", color="tab:blue")
        ax.set_yscale("log")
        ax.set_xticks(x, ["x", "y", "z"])
        ax.set_title(f"{name} RMS error over steps ({unit})", fontsize=10)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[-1].legend(fontsize=8, **OUTSIDE)  # one legend, beside the last panel: between panels it would cover the next
    return _png(fig)


def allan(tables: dict, channels: dict, triad: str) -> bytes:
    """Measured ADEV with its 68 % intervals, the fitted model and, for x, its components."""
    name, factor, unit = _TRIADS[triad]
    offset = 0 if triad == "gyro" else 3
    tau = tables["taus_s"]
    fig = Figure(figsize=(9, 5))
    ax = fig.subplots()
    dense = np.logspace(np.log10(tau[0]), np.log10(tau[-1]), 300)
    for i, color in enumerate(_COLORS):
        c = offset + i
        dev, lo, hi = tables["adev"][:, c] * factor, tables["adev_low"][:, c] * factor, tables["adev_high"][:, c] * factor
        ax.errorbar(tau, dev, yerr=[dev - lo, hi - dev], fmt="o", ms=2.5, color=color, alpha=0.6, label=f"{'xyz'[i]} measured")
        terms = channels[f"{triad}_{'xyz'[i]}"]["terms_si"]
        coefficients, components = _components(terms, dense)
        total = np.sqrt(np.sum(components, axis=0)) * factor if components else None
        if total is not None:
            ax.loglog(dense, total, "-", color=color, lw=1.2, label=f"{'xyz'[i]} fit")
        if i == 0:
            for label, comp in zip(coefficients, components):
                ax.loglog(dense, np.sqrt(comp) * factor, "--", lw=0.9, color="0.35")
                k = len(dense) // 2
                ax.annotate(label, (dense[k], np.sqrt(comp[k]) * factor), fontsize=7, color="0.3")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("averaging time tau (s)")
    ax.set_ylabel(f"Allan deviation ({unit})")
    ax.set_title(f"{name}: overlapping Allan deviation, fitted noise terms (x components dashed)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, **OUTSIDE)
    return _png(fig)


def _components(terms: dict, tau: np.ndarray):
    """The estimated terms' Allan variances at ``tau`` from a noise document's ``terms_si``."""
    from analysis.noise_terms import POWER_LAWS, gm_avar_shape, power_law_avar  # scipy.optimize comes with it

    labels = {"quantization": "quantisation", "random_walk": "white (random walk)", "bias_instability": "flicker",
              "rate_random_walk": "rate random walk", "rate_ramp": "rate ramp"}
    names, comps = [], []
    for term in POWER_LAWS:
        e = terms[term]
        if e["status"] == "estimated":
            names.append(labels[term])
            comps.append(e["value"] ** 2 * power_law_avar(term, tau))
    if terms["gm_sigma"]["status"] == "estimated":
        names.append("Gauss-Markov")
        comps.append(terms["gm_sigma"]["value"] ** 2 * gm_avar_shape(tau, terms["gm_tau"]["value"]))
    return names, comps


def _envelope(t: np.ndarray, y: np.ndarray, pick, bins: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """``y`` against ``t`` reduced to ``bins`` points for display, each the
    ``pick`` (np.minimum or np.maximum) of its bin at the bin's first time:
    a trace of 72 000 points draws a second slower and looks the same."""
    if len(t) <= bins:
        return t, y
    edges = np.linspace(0, len(t), bins + 1).astype(int)[:-1]
    return t[edges], pick.reduceat(y, edges)


def kalman(tables: dict, triad: str) -> bytes:
    name, factor, unit = _TRIADS[triad]
    offset = 0 if triad == "gyro" else 3
    t = tables["kalman_time_s"]
    fig = Figure(figsize=(9, 6))
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axes):
        est = tables["kalman_estimate"][:, offset + i] * factor
        band = 3 * tables["kalman_sigma"][:, offset + i] * factor
        tb, low = _envelope(t, est - band, np.minimum)
        _, high = _envelope(t, est + band, np.maximum)
        ax.fill_between(tb, low, high, color=_COLORS[i], alpha=0.2, lw=0, label="±3 sigma")
        tl, lo_line = _envelope(t, est, np.minimum)
        _, hi_line = _envelope(t, est, np.maximum)
        # each bin's lowest then highest value: the line's full excursion, at the figure's resolution
        ax.plot(np.repeat(tl, 2), np.column_stack([lo_line, hi_line]).ravel(), color=_COLORS[i], lw=0.7, label="estimate")
        ax.set_ylabel(f"{'xyz'[i]} ({unit})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, **OUTSIDE)
    axes[-1].set_xlabel("time in the record (s)")
    return _png(fig, f"{name}: Kalman estimate of the Gauss-Markov bias instability")


def control_chart(measurement: dict) -> bytes:
    """Individuals and moving-range charts of one measurement of an SPC study
    (bench/spc.py's document), a row per group (station or position): the
    values in run order, centre and 3-sigma limits from the baseline, the
    specification limits, and the points a run rule flags in red."""
    groups = [(key, g) for key, g in measurement["groups"].items() if g["chart"] is not None]
    fig = Figure(figsize=(11, 2.6 * max(len(groups), 1)))
    axes = np.atleast_2d(fig.subplots(max(len(groups), 1), 2, squeeze=False, gridspec_kw={"width_ratios": (3, 1)}))
    unit = measurement["unit"]
    for (key, g), (ax, ax_mr) in zip(groups, axes):
        c = g["chart"]
        x = np.array([p["value"] for p in g["points"]])
        idx = np.arange(len(x))
        flagged = np.array(sorted({i for found in c["signals"].values() for i in found}), dtype=int)
        ax.plot(idx, x, "-o", ms=3, lw=0.8, color="tab:blue")
        if len(flagged):
            ax.plot(flagged, x[flagged], "o", ms=5, color="tab:red")
        for level, style in ((c["centre"], "-"), (c["lower"], "--"), (c["upper"], "--")):
            ax.axhline(level, color="0.3", lw=0.9, ls=style)
        for spec in (measurement["low"], measurement["high"]):
            if spec is not None:
                ax.axhline(spec, color="tab:red", lw=1.0, ls=":")
        if c["baseline"] < len(x):
            ax.axvline(c["baseline"] - 0.5, color="0.6", lw=0.8)
        ax.set_ylabel(f"{key}\n({unit})")
        ax.grid(True, alpha=0.3)
        mr = np.abs(np.diff(x))
        ax_mr.plot(idx[1:], mr, "-o", ms=2.5, lw=0.7, color="tab:green")
        ax_mr.axhline(c["mr_centre"], color="0.3", lw=0.9)
        ax_mr.axhline(c["mr_upper"], color="0.3", lw=0.9, ls="--")
        ax_mr.set_ylabel(f"moving range ({unit})")
        ax_mr.grid(True, alpha=0.3)
    # no legend over the data: the caption says what is what
    axes[-1][0].set_xlabel("unit, in run order (red: flagged by a run rule; dashed: 3-sigma limits; dotted red: "
                           "specification limits)")
    axes[-1][1].set_xlabel("unit")
    fig.subplots_adjust(left=0.09, right=0.97, bottom=0.5 / fig.get_size_inches()[1] + 0.05, top=0.9, wspace=0.25)
    buf = io.BytesIO()
    fig.suptitle(f"{measurement['name']}: individuals and moving-range charts")
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()
