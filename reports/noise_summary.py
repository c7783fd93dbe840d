"""Noise terms in the field's units, and a text summary.

A term is shown as ``value ± sigma`` only when the fit estimated it; a term
not found in the data as ``< upper`` (its 95 % upper bound) or ``not found``,
and terms the data cannot tell apart as ``not separable from X``: never a
number with a sigma for what the data do not determine.
"""

from __future__ import annotations

import math

from analysis.noise_terms import ESTIMATED, NOT_FOUND, NoiseTerms, Term
from common import units as u

_DEG = 1.0 / u.DEGREE
_UG = 1.0 / (u.STANDARD_GRAVITY * 1e-6)

# channel kind -> summary name -> (SI term, factor from SI, unit)
_UNITS = {
    "gyro": {
        "noise_density": ("noise_density", _DEG, "deg/s/sqrt(Hz)"),
        "angle_random_walk": ("random_walk", _DEG * 60.0, "deg/sqrt(h)"),
        "bias_instability": ("bias_instability", _DEG * 3600.0, "deg/h"),
        "allan_floor_over_0664": ("allan_floor_over_0664", _DEG * 3600.0, "deg/h"),
        "rate_random_walk": ("rate_random_walk", _DEG * 3600.0 * 60.0, "deg/h/sqrt(h)"),
        "rate_ramp": ("rate_ramp", _DEG * 3600.0**2, "deg/h^2"),
        "quantization": ("quantization", _DEG * 3600.0, "arcsec"),
        "gauss_markov_sigma": ("gm_sigma", _DEG, "deg/s"),
        "gauss_markov_tau": ("gm_tau", 1.0, "s"),
    },
    "accel": {
        "noise_density": ("noise_density", _UG, "ug/sqrt(Hz)"),
        "velocity_random_walk": ("random_walk", 60.0, "m/s/sqrt(h)"),
        "bias_instability": ("bias_instability", _UG, "ug"),
        "allan_floor_over_0664": ("allan_floor_over_0664", _UG, "ug"),
        "rate_random_walk": ("rate_random_walk", _UG * 60.0, "ug/sqrt(h)"),
        "rate_ramp": ("rate_ramp", _UG * 3600.0, "ug/h"),
        "quantization": ("quantization", 1e3, "mm/s"),
        "gauss_markov_sigma": ("gm_sigma", _UG * 1e-3, "mg"),
        "gauss_markov_tau": ("gm_tau", 1.0, "s"),
    },
}
_NAMES = {"quantization": "quantisation", "random_walk": "white noise", "bias_instability": "flicker",
          "rate_random_walk": "rate random walk", "rate_ramp": "rate ramp", "gauss_markov": "Gauss-Markov",
          "gm_sigma": "Gauss-Markov", "gm_tau": "Gauss-Markov"}


def _entry(t: Term) -> dict:
    return {"status": t.status, "value": t.value, "sigma": t.sigma, "upper_95": t.upper, "partner": t.partner}


def terms_si(terms: NoiseTerms) -> dict[str, dict]:
    """{term: {status, value, sigma, upper_95, partner}}, SI, with the derived
    ``noise_density`` (one-sided, sqrt(2) N) and ``allan_floor_over_0664``
    (a plain number or None: a property of the Allan deviation, not a fit)."""
    out = {t.name: _entry(t) for t in terms.terms}
    n = terms["random_walk"]
    out["noise_density"] = {**_entry(n), **{k: (None if v is None else math.sqrt(2.0) * v)
                                            for k, v in (("value", n.value), ("sigma", n.sigma), ("upper_95", n.upper))}}
    floor = terms.allan_floor_over_0664
    out["allan_floor_over_0664"] = {"status": ESTIMATED if floor is not None else NOT_FOUND, "value": floor,
                                    "sigma": None, "upper_95": None, "partner": None,
                                    **({} if floor is not None else {"note": "no floor: the deviation only falls"})}
    return out


def field_units(channel: str, si: dict[str, dict]) -> dict[str, dict]:
    """{summary term: {status, value, sigma, upper_95, partner, unit}} in the
    field's units for a channel named gyro_* or accel_*, from :func:`terms_si`."""
    out = {}
    for name, (attr, factor, unit) in _UNITS[channel.split("_")[0]].items():
        e = si[attr]
        scaled = {k: (None if e[k] is None else e[k] * factor) for k in ("value", "sigma", "upper_95")}
        out[name] = {**e, **scaled, "unit": unit}
    return out


def cell_text(entry: dict) -> str:
    """One summary entry as shown in the tables: ``value ± sigma``, ``< upper``,
    ``not found`` or ``not separable from X (< upper)``."""
    if entry["status"] == ESTIMATED:
        return f"{entry['value']:.4g}" + (f" ± {entry['sigma']:.2g}" if entry["sigma"] else "")
    if entry.get("note"):
        return entry["note"].split(":")[0]
    bound = f"< {entry['upper_95']:.2g}" if entry.get("upper_95") is not None else ""
    if entry["status"] == NOT_FOUND:
        return bound or "not found"
    return f"~ {_NAMES.get(entry['partner'], entry['partner'])}" + (f" ({bound})" if bound else "")


LEGEND = ("± 1 sigma where the data determine a term; '< x' a term not found, with its 95 % upper bound; "
          "'~ X' a term the data cannot tell apart from X (each could explain the same feature)")


def _number(v) -> str:
    return "-" if v is None else format(v, ".4g")


def format_noise_summary(title: str, channels: dict[str, dict], duration_s: float | None = None) -> str:
    """A table of the noise terms of six channels from a noise document's ``channels``;
    with the record's ``duration_s``, what it can and cannot show."""
    lines = [title]
    if duration_s is not None:
        lo, hi = next(iter(channels.values()))["fit"]["taus_s"]
        lines.append(f"  record {duration_s:.4g} s; the fit spans tau {lo:.3g}-{hi:.3g} s: terms that show only at "
                     f"longer averaging times (a longer correlation time, rate random walk) cannot be seen in it")
    for kind in ("gyro", "accel"):
        names = [n for n in channels if n.startswith(kind)]
        terms = list(channels[names[0]]["summary"])
        lines.append(f"  {kind + ' term':<24}" + "".join(f"{n:>26}" for n in names) + "  unit")
        for term in terms:
            cells = [cell_text(channels[n]["summary"][term]) for n in names]
            lines.append(f"  {term:<24}" + "".join(f"{c:>26}" for c in cells) + f"  {channels[names[0]]['summary'][term]['unit']}")
        acf = [channels[n]["correlation_time_acf_s"] for n in names]
        lines.append(f"  {'tau from autocorrelation':<24}" + "".join(f"{_number(a):>26}" for a in acf) + "  s")
        conv = [channels[n]["kalman_convergence_s"] for n in names]
        lines.append(f"  {'Kalman convergence':<24}" + "".join(f"{_number(c):>26}" for c in conv) + "  s")
        fits = [f"{channels[n]['fit']['chi2']:.1f} / {channels[n]['fit']['dof']}" for n in names]
        lines.append(f"  {'fit chi2 / dof':<24}" + "".join(f"{c:>26}" for c in fits))
    lines.append(f"  {LEGEND}")
    return "\n".join(lines)
