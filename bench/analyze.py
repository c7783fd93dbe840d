"""Step means of a stored run: the bridge between run files and the analyses.

For every completed position, wait and rate step with a record window, the
mean IMU outputs inside the window and the mean reference inputs computed
from the recorded table state, the step's mount and the run's site.
"""

from __future__ import annotations

import json
import math

import h5py
import numpy as np

from analysis.deterministic import DYNAMIC, STATIC, StepMeans
from analysis.earth import Site
from analysis.kinematics import AxisChain
from analysis.reference import step_reference
from bench.errors import RunFileError
from bench.runstore import open_run

STATIC_RATE = math.radians(1e-3)  # rad/s: a step whose table turns slower than this is static


def _chain_and_site(f: h5py.File) -> tuple[AxisChain, Site]:
    t, s = f["table"].attrs, f["site"].attrs
    chain = AxisChain(tuple(str(n) for n in t["axis_names"]), np.array(t["axis_vectors"], dtype=float), float(s["heading_rad"]))
    return chain, Site(float(s["latitude_rad"]), float(s["height_m"]), float(s["heading_rad"]))


def run_step_means(path) -> dict[str, list[StepMeans]]:
    """{imu name: [StepMeans ...]} for every usable step of the run at ``path``."""
    out: dict[str, list[StepMeans]] = {}
    with open_run(path) as f:
        chain, site = _chain_and_site(f)
        lever = {name: np.array(g.attrs["lever_arm_m"], dtype=float) for name, g in f["imus"].items()}
        out = {name: [] for name in f["imus"]}
        for key in sorted(f["steps"]):
            g = f["steps"][key]
            a = g.attrs
            if a["status"] != "complete" or a["kind"] not in ("position", "wait", "rate"):
                continue
            window = (float(a["record_start"]), float(a["record_end"]))
            if not (window[1] > window[0]):
                continue
            table = g["table"]
            tt, angle, rate = table["time"][()], table["angle"][()], table["rate"][()]
            inside = (tt >= window[0]) & (tt <= window[1])
            kind = DYNAMIC if a["kind"] == "rate" else STATIC
            if kind == STATIC and inside.any() and np.abs(rate[inside]).max() > STATIC_RATE:
                continue  # not at rest: a wait while something still turns
            label = f"{int(a['index'])}: {a['name']}"
            for name, ig in g["imu"].items():
                t = ig["time"][()]
                w = (t >= window[0]) & (t <= window[1])
                if not w.any():
                    raise RunFileError(f"{path}: step {label} has no {name} sample in its record window")
                ref = step_reference(chain, site, np.array(ig.attrs["mount"]), lever[name], tt, angle, rate, window)
                out[name].append(StepMeans(kind, ig["gyro"][w].mean(axis=0), ig["accel"][w].mean(axis=0), ref.omega,
                                           ref.force, ref.time, label))
    return out


def run_truth(path) -> dict[str, dict[str, np.ndarray]]:
    """The true error parameters stored by a simulated run, {imu: {name: array}}."""
    with open_run(path) as f:
        return {name: {k: np.array(v) for k, v in g["truth"].attrs.items()} for name, g in f["imus"].items() if "truth" in g}


def dut_serials(path) -> dict[str, str]:
    with open_run(path) as f:
        return json.loads(f.attrs["dut_serials"])
