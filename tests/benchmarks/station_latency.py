"""Benchmark: the operator station's live view, in Debian's Chromium.

`bench serve` on the built-in simulated station (1 kHz IMU) at real time
(`--speed 1`), one browser following a run of a 60 s procedure. Prints:

- the delay from a sample's arrival at the server to its point being drawn
  on the page, for every points message the page drew (each stamped with
  the arrival of the oldest sample in it, and read after the frame that
  shows it): median, 95th percentile, largest. Target: the 95th
  percentile under 250 ms.
- the server process's CPU while it streams (user + system over the run,
  /proc), the simulation of the station included, as a share of one core.
  Target: under 10 %.

Exits non-zero when a target is missed. ``--screenshots DIR`` also saves
the live view (mid-run) and the result screen as PNG (docs/station-app.md).

    python tests/benchmarks/station_latency.py [--screenshots docs/figures]
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.station_server import station_server  # noqa: E402

PROCEDURE = """
procedure: latency-benchmark
defaults:
  position: {settle: {tolerance: 0.01 deg, time: 0.5 s}, record: 20 s}
steps:
  - position: {attitude: {up: +x}}
  - position: {attitude: {up: +y}}
  - position: {attitude: {up: +z}}
"""
DELAY_TARGET_S = 0.25
CPU_TARGET = 0.10


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def server_pid(base: str) -> int:
    port = base.rsplit(":", 1)[1]
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"serve" in cmd and b"--approved" in cmd:
                return int(entry.name)
    raise SystemExit(f"no bench serve process found for port {port}")


def browser_options(work: Path):
    from selenium import webdriver

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1300,1000",
                 f"--user-data-dir={work / 'profile'}"):
        options.add_argument(flag)
    return options


def run_in_browser(base: str, work: Path, test: int, serial: str, live_shot: Path | None = None,
                   live_after_s: float = 0.0, result_shot: Path | None = None) -> tuple[list[float], float, float]:
    """Start ``test`` from the page and follow it to its end: (delays drawn, server CPU s, wall s while it ran)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select, WebDriverWait

    def phase(b) -> str:
        return b.find_element(By.TAG_NAME, "body").get_attribute("data-phase") or ""

    pid = server_pid(base)
    browser = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=browser_options(work))
    try:
        browser.get(base + "/")
        WebDriverWait(browser, 30).until(lambda b: b.find_element(By.TAG_NAME, "body").get_attribute("data-connected") == "yes")
        Select(browser.find_element(By.ID, "test")).select_by_value(str(test))
        browser.find_element(By.CSS_SELECTOR, "input.serial").send_keys(serial)
        cpu0, wall0 = cpu_seconds(pid), time.monotonic()
        browser.find_element(By.ID, "start-button").click()
        if live_shot is not None:
            time.sleep(live_after_s)
            browser.save_screenshot(str(live_shot))
        WebDriverWait(browser, 600, poll_frequency=0.2).until(lambda b: phase(b) in ("analysing", "done"))
        cpu1, wall1 = cpu_seconds(pid), time.monotonic()
        delays = sorted(browser.execute_script("return window.stationDelays || []"))
        if result_shot is not None:
            WebDriverWait(browser, 120).until(lambda b: phase(b) == "done")
            browser.save_screenshot(str(result_shot))
    finally:
        browser.quit()
    return delays, cpu1 - cpu0, wall1 - wall0


def main(argv: list[str]) -> int:
    shots = Path(argv[argv.index("--screenshots") + 1]) if "--screenshots" in argv else None
    work = Path(tempfile.mkdtemp(prefix="station-latency-"))
    (work / "p.yaml").write_text(PROCEDURE)
    approved = work / "approved.yaml"
    approved.write_text("approved:\n  - {name: latency, procedure: p.yaml, approved_by: benchmark}\n")
    with station_server(work / "runs", approved=approved, speed=1.0) as base:
        delays, cpu_s, wall_s = run_in_browser(base, work, 0, "LATENCY-1")
    if shots is not None:  # the quick calibration against the tactical limits, at 5x real time
        with station_server(work / "shots", speed=5.0) as base:
            run_in_browser(base, work, 0, "SN-1042", shots / "station-live.png", 6.0, shots / "station-result.png")
    if not delays:
        print("no points were drawn: the page recorded no delay")
        return 1
    n = len(delays)
    median, p95, worst = delays[n // 2], delays[min(n - 1, int(0.95 * n))], delays[-1]
    cpu = cpu_s / wall_s
    print(f"station live view, {date.today()}, {platform.node()} ({os.cpu_count()} cores), bench serve --speed 1, "
          f"1 kHz IMU, {wall_s:.1f} s streamed, {n} points messages drawn")
    print(f"sample arrival -> drawn: median {1e3 * median:.1f} ms, 95th percentile {1e3 * p95:.1f} ms, "
          f"largest {1e3 * worst:.1f} ms (target: 95th percentile < {1e3 * DELAY_TARGET_S:.0f} ms)")
    print(f"server CPU while streaming: {100 * cpu:.1f} % of one core, simulation included (target < {100 * CPU_TARGET:.0f} %)")
    missed = [name for name, ok in (("delay", p95 < DELAY_TARGET_S), ("CPU", cpu < CPU_TARGET)) if not ok]
    print("targets missed: " + ", ".join(missed) if missed else "targets met")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
