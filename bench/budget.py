"""A procedure's uncertainty budget on a station, before anything moves:
`bench plan PROCEDURE [--noise noise.json] [--limits L]` (docs/test-design.md).

The steps and their reference inputs come from the compiled plan
(:func:`bench.coverage.plan_steps`); the noise of each IMU from the station's
description of its simulated unit, or from a noise analysis of a previous
static run (``noise.json``, :mod:`bench.noise`); the propagation is
:func:`analysis.uncertainty_budget.predict_calibration`. Against limits, each
parameter's predicted 1-sigma gives its test uncertainty ratio (half the
tolerance over U = k u, flagged below 4:1) and, under the limits' decision
rule, how a unit at a limit is decided; a limit on a parameter's sigma is
compared with the predicted sigma itself.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from analysis.deterministic import NotEnoughData
from analysis.uncertainty_budget import AxisNoise, NoiseBudget, UncertaintyBudget, predict_calibration, predict_noise, triad_noise
from bench.coverage import plan_steps
from bench.plan import Plan, PositionStep, TemperatureStep, WaitStep
from common.errors import BenchError
from reports.limits import TUR_WARNING, Limits
from reports.measurements import GROUPS, display_unit



@dataclass(frozen=True)
class ImuNoise:
    """The noise model of one IMU: accelerometer and gyro axes, and where it came from."""

    accel: tuple[AxisNoise, ...]
    gyro: tuple[AxisNoise, ...]
    source: str
    notes: tuple[str, ...] = ()


def station_noise(plan: Plan) -> dict[str, ImuNoise | str]:
    """{imu: its noise model, or why there is none} from the station's description."""
    out: dict[str, ImuNoise | str] = {}
    for imu in plan.station.imus:
        if imu.truth is None:
            out[imu.name] = ("the station describes no noise for it (a real IMU): give --noise, a noise.json "
                             "of a static run of it (bench run procedures/static.yaml, then bench noise)")
            continue
        out[imu.name] = ImuNoise(triad_noise(imu.truth.accel_stochastic, imu.sample_rate_hz),
                                 triad_noise(imu.truth.gyro_stochastic, imu.sample_rate_hz),
                                 "the station's description of its simulated unit")
    return out


def noise_models(plan: Plan, noise_path: str | None) -> dict[str, ImuNoise | str]:
    """{imu: its noise model, or why there is none}: the noise analysis ``noise_path`` (``--noise``)
    for every IMU, else the station's description of each."""
    if noise_path:
        model = document_noise(noise_path)
        return {imu.name: model for imu in plan.station.imus}
    return station_noise(plan)


def _term(terms: dict, name: str, notes: list[str], channel: str) -> float:
    entry = terms.get(name) or {}
    status = entry.get("status")
    if status == "estimated" and entry.get("value") is not None:
        return float(entry["value"])
    if status == "not separable" and entry.get("upper_95") is not None:
        notes.append(f"{channel} {name}: not separable from {entry.get('partner')}; taken at its 95 % upper bound")
        return float(entry["upper_95"])
    return 0.0


def document_noise(path: str | Path) -> ImuNoise:
    """The noise model of a noise analysis (noise.json, format bench-noise version 2), SI."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        if doc.get("format") != "bench-noise" or int(doc.get("version", 0)) < 2:
            raise BenchError(f"{path}: not a noise analysis of this version (format bench-noise, version 2 or later): "
                             "run bench noise RUN.h5 again")
        rate = float(doc["rate_hz"])
        notes: list[str] = []
        triads = {}
        for triad in ("accel", "gyro"):
            axes = []
            for axis in "xyz":
                channel = f"{triad}_{axis}"
                terms = doc["channels"][channel]["terms_si"]
                walk = _term(terms, "random_walk", notes, channel)  # N: a window mean's variance N^2 / T
                if _term(terms, "bias_instability", notes, channel):
                    notes.append(f"{channel}: a flicker bias instability is not in the prediction (no finite model)")
                tau = _term(terms, "gm_tau", notes, channel)
                axes.append(AxisNoise(density=math.sqrt(2.0) * walk, gm_sigma=_term(terms, "gm_sigma", notes, channel),
                                      gm_tau=tau if tau > 0 else 1.0,
                                      rate_random_walk=_term(terms, "rate_random_walk", notes, channel),
                                      angle_quantisation=_term(terms, "quantization", notes, channel),
                                      sample_rate_hz=rate))
            triads[triad] = tuple(axes)
    except OSError as exc:
        raise BenchError(f"--noise {path}: cannot be read: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise BenchError(f"--noise {path}: not a noise analysis (noise.json) this version reads "
                         f"({type(exc).__name__}: {exc})") from None
    return ImuNoise(triads["accel"], triads["gyro"], f"{path} (DUT {doc.get('dut', '?')})", tuple(dict.fromkeys(notes)))


NOT_PREDICTED = "the budget covers K, b and G at one temperature (not the scale factors' shape or temperature terms)"


def over_temperature(plan: Plan) -> str:
    """Why the plan's calibration has no budget, being over temperature ('' if at one):
    bench analyze fits a run at more than one chamber setpoint over temperature
    (:mod:`analysis.thermal_calibration`), a model the prediction does not cover yet."""
    setpoints = {s.setpoint for s in plan.steps if isinstance(s, TemperatureStep)}
    if len(setpoints) < 2:
        return ""
    return (f"a calibration over temperature ({len(setpoints)} chamber setpoints): its uncertainty is not predicted "
            "(the prediction covers a calibration at one temperature)")


def plan_budget(plan: Plan, noise: dict[str, ImuNoise | str]) -> dict[str, UncertaintyBudget | str]:
    """{imu: its calibration's budget, or why there is none}."""
    out: dict[str, UncertaintyBudget | str] = {}
    if why := over_temperature(plan):
        return {name: why for name in plan_steps(plan)}
    for name, steps in plan_steps(plan).items():
        model = noise.get(name, "no noise model")
        if isinstance(model, str):
            out[name] = model
            continue
        try:
            out[name] = predict_calibration(steps, model.accel, model.gyro)
        except NotEnoughData as exc:
            out[name] = f"the calibration will be refused: {exc}"
    return out


def noise_step(plan: Plan):
    """The step the noise analysis will take (bench/noise.py: a static step with a record, one tagged
    ``noise`` first, then the longest, the first of equally long ones), or None."""
    best = None
    for step in plan.steps:
        if isinstance(step, (PositionStep, WaitStep)) and step.record > 0:
            score = ("noise" in step.tags, step.record)
            if best is None or score > best[0]:
                best = (score, step)
    return None if best is None else best[1]


def plan_noise_budget(plan: Plan, noise: dict[str, ImuNoise | str]) -> dict[str, NoiseBudget | str]:
    """{imu: the noise analysis's budget, or why there is none}."""
    step = noise_step(plan)
    out: dict[str, NoiseBudget | str] = {}
    for imu in plan.station.imus:
        model = noise.get(imu.name, "no noise model")
        if isinstance(model, str):
            out[imu.name] = model
        elif step is None:
            out[imu.name] = "the procedure has no static step with a record for the noise analysis"
        else:
            out[imu.name] = predict_noise(step.record, imu.sample_rate_hz, model.accel, model.gyro)
    return out


def _shown(value: float, unit: str, factor: float) -> str:
    return f"{value / factor:.4g} {unit}"


def _span(limit) -> str:
    f = limit.unit_factor
    if limit.compare == "EQT":
        return f"{limit.nominal / f:.4g} ± {limit.tolerance / f:.4g} {limit.unit}"
    if limit.low is not None and limit.high is not None:
        return f"{limit.low / f:.4g}..{limit.high / f:.4g} {limit.unit}"
    return f"<= {limit.high / f:.4g} {limit.unit}" if limit.high is not None else f">= {limit.low / f:.4g} {limit.unit}"


def decision_at_limit(rule) -> str:
    """How the limits' rule decides a unit whose true value is at a limit, in words."""
    if rule.rule == "guarded":
        wrong = 0.5 * math.erfc(rule.k / math.sqrt(2.0))  # P(Z > k)
        return (f"guarded, w = {rule.k:g} u: a unit at a limit is passed wrongly (just outside) or failed wrongly "
                f"(just inside) with {100 * wrong:.1f} % each; otherwise conditional")
    return "simple: a unit at a limit is passed or failed wrongly with 50 % each"


def budget_table(budget: UncertaintyBudget | NoiseBudget, limits: Limits | None) -> list[str]:
    """The budget as lines: per parameter its predicted 1-sigma (and, for a noise term, the value the
    model expects), and against ``limits`` its TUR, or for a limit on its sigma whether the prediction
    meets it."""
    by_name = {lim.name: lim for lim in limits.limits} if limits else {}
    k = limits.rule.k if limits else 2.0
    noise = isinstance(budget, NoiseBudget)
    not_determined = {} if noise else budget.not_determined
    lines = [f"  {'parameter':<28}" + (f"  {'expected':>18}" if noise else "") + f"  {'predicted 1-sigma':>18}"
             + (f"  {'limit':>22}  {f'TUR (half-tolerance / {k:g}u)':<26}" if limits else "")]
    analysis = "noise" if noise else "calibration"
    # a calibration's *_sigma groups are the uncertainties themselves; a noise group's gauss_markov_sigma is a term
    names = [f"{group}.{member}" for group, g in GROUPS.items() if g.analysis == analysis
             and (noise or not group.endswith(("_sigma", "residual"))) for member in g.members]
    for name in names:
        if name in not_determined:
            lines.append(f"  {name:<28}  not determined: {not_determined[name]}")
            continue
        limit = by_name.get(name)
        if name not in budget.sigma:
            if limit is not None:  # limited, and the budget has no prediction for it: said, not left out
                lines.append(f"  {name:<28}  not predicted: {NOT_PREDICTED}")
            continue
        sigma = budget.sigma[name]
        unit, factor = (limit.unit, limit.unit_factor) if limit else display_unit(name)
        line = f"  {name:<28}" + (f"  {_shown(budget.expected[name], unit, factor):>18}" if noise else "") \
            + f"  {_shown(sigma, unit, factor):>18}"
        if limit is not None:
            tur = limit.tur(sigma, k)
            span = _span(limit)
            # a one-sided limit on a signed quantity has no tolerance zone to take a ratio of: said, not left blank
            flag = ("no TUR: one-sided limit on a signed quantity" if tur is None else
                    f"{tur:.3g}:1" + ("  below 4:1" if tur < TUR_WARNING else ""))
            line += f"  {span:>22}  {flag:<26}"
        group, member = name.rsplit(".", 1)
        sigma_limit = by_name.get(f"{group}_sigma.{member}")
        if sigma_limit is not None and sigma_limit.high is not None:
            meets = sigma <= sigma_limit.high
            line += (f"  sigma limit {sigma_limit.high / sigma_limit.unit_factor:.4g} {sigma_limit.unit}: "
                     + ("met" if meets else f"NOT met ({sigma / sigma_limit.high:.2f}x the limit)"))
        lines.append(line)
    return lines
