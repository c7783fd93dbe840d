"""Noise terms in the field's units, and a text summary."""

from __future__ import annotations

import math

from analysis.noise_terms import NoiseTerms

_DEG = 180.0 / math.pi
_UG = 1.0 / 9.80665e-6

# channel kind -> term -> (attribute, factor from SI, unit)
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
_SIGMA = {"noise_density": "random_walk_sigma", "random_walk": "random_walk_sigma", "gm_sigma": "gm_sigma_sigma",
          "gm_tau": "gm_tau_sigma", "bias_instability": "bias_instability_sigma",
          "rate_random_walk": "rate_random_walk_sigma", "rate_ramp": "rate_ramp_sigma", "quantization": "quantization_sigma"}


def field_units(channel: str, terms: NoiseTerms) -> dict[str, dict]:
    """{term: {"value", "sigma", "unit"}} for a channel named gyro_* or accel_*."""
    out = {}
    for name, (attr, factor, unit) in _UNITS[channel.split("_")[0]].items():
        value = getattr(terms, attr)
        sigma_attr = _SIGMA.get(attr)
        sigma = getattr(terms, sigma_attr) if sigma_attr else None
        if attr == "noise_density" and sigma is not None:
            sigma *= math.sqrt(2.0)
        out[name] = {"value": value * factor, "sigma": None if sigma is None else sigma * factor, "unit": unit}
    return out


def format_noise_summary(title: str, channels: dict[str, dict]) -> str:
    """A table of the noise terms of six channels from a noise document's ``channels``."""
    lines = [title]
    for kind in ("gyro", "accel"):
        names = [n for n in channels if n.startswith(kind)]
        terms = list(channels[names[0]]["summary"])
        lines.append(f"  {kind + ' term':<24}" + "".join(f"{n:>26}" for n in names) + "  unit")
        for term in terms:
            cells = []
            for n in names:
                t = channels[n]["summary"][term]
                cells.append(f"{t['value']:.4g}" + (f" ± {t['sigma']:.2g}" if t["sigma"] else ""))
            lines.append(f"  {term:<24}" + "".join(f"{c:>26}" for c in cells) + f"  {channels[names[0]]['summary'][term]['unit']}")
        acf = [channels[n]["correlation_time_acf_s"] for n in names]
        lines.append(f"  {'tau from autocorrelation':<24}" + "".join(f"{'-' if a is None else format(a, '.4g'):>26}" for a in acf) + "  s")
        conv = [channels[n]["kalman_convergence_s"] for n in names]
        lines.append(f"  {'Kalman convergence':<24}" + "".join(f"{c:>26.4g}" for c in conv) + "  s")
    return "\n".join(lines)
