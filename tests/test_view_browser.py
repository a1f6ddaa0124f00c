"""The live view as a user sees it: ``rig replay ... --serve`` (and ``rig run tob --serve`` on the
simulated rig) opened in headless Chromium, a screenshot, and each panel checked.

Checked per panel (regions from the blueprint's shares, see ``tests.browser_support``): not
blank, not one colour over most of its area, and what it must show: each time series in its
colour, the orbit inside a closed clearance circle, the whirl as a closed curve, one curve per
stack in the TOB chart, rows in the event log. The served viewer listens on 127.0.0.1 only and
its ports close when the command ends (SIGTERM). Skipped without Chromium or playwright, a
failure under ``CI=true``. ``RIG_FIGURE_OUT=docs/figures/live-view.png`` keeps the sample's
screenshot (the README's figure).
"""

from __future__ import annotations

import io
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rig.view.layout import CLEARANCE_COLOUR, ORBIT_COLOUR, STACK_COLOURS, STYLE
from tests.browser_support import (
    CHROMIUM,
    CHROMIUM_ARGS,
    ROOT,
    VIEWPORT,
    ServedCommand,
    colour_mask,
    crop,
    listening_addresses,
    panel_problems,
    panel_regions,
    port_open,
    require_browser,
    ring_coverage,
)

pytestmark = pytest.mark.browser

SAMPLE = ROOT / "recordings" / "sample" / "tob-sample.mcap"
QUICK = ROOT / "config" / "protocols" / "tob-quick.yaml"
#: panel -> the series colour it must show
SERIES_PANELS = {
    "speed": STYLE["speed/top"][1],
    "tob": STYLE["load/tob"][1],
    "wob": STYLE["load/wob"][1],
    "spindle": STYLE["spindle/position"][1],
    "rop": STYLE["spindle/rop"][1],
}
#: the data may take this long to reach a software-rendered viewer on a loaded machine
DATA_TIMEOUT_S = 240.0


def screenshot_problems(png: bytes, stacks: int, whirl_closed: bool = True) -> list[str]:
    """Everything wrong with the screenshot (empty: every panel is drawn and readable)."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    regions = panel_regions((image.shape[1], image.shape[0]))
    problems: list[str] = []
    for name, region in regions.items():
        problems += panel_problems(crop(image, region), name)
    for name, colour in SERIES_PANELS.items():
        n = int(colour_mask(crop(image, regions[name]), colour, tol=40).sum())
        if n < 40:
            problems.append(f"{name}: its series (colour {colour}) drawn on {n} px only")
    orbit = crop(image, regions["orbit"])
    closed, radius = ring_coverage(colour_mask(orbit, CLEARANCE_COLOUR, tol=40))
    if closed < 0.95 or radius < 0.25 * min(orbit.shape[:2]):
        problems.append(f"orbit: clearance circle {closed:.0%} closed, radius {radius:.0f} px")
    if colour_mask(orbit, ORBIT_COLOUR, tol=70).sum() < 10:
        problems.append("orbit: no orbit points")
    closed, radius = ring_coverage(colour_mask(crop(image, regions["whirl"]), ORBIT_COLOUR))
    if whirl_closed and (closed < 0.8 or radius < 10):
        problems.append(f"whirl: the orbit is {closed:.0%} of a closed curve, {radius:.0f} px")
    chart = crop(image, regions["tob_vs_speed"])
    for i in range(stacks):
        n = int(colour_mask(chart, STACK_COLOURS[i], tol=40).sum())
        if n < 30:
            problems.append(f"tob_vs_speed: stack {i}'s curve (colour {STACK_COLOURS[i]}) {n} px")
    return problems


def panel_pixels(png: bytes) -> np.ndarray:
    """The panels' area of a screenshot (the top bar's latency readout always changes)."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    regions = panel_regions((image.shape[1], image.shape[0]))
    return np.concatenate([crop(image, r).reshape(-1) for r in regions.values()])


def look(url: str, stacks: int, out: Path, whirl_closed: bool) -> tuple[list[str], float]:
    """Open ``url`` in headless Chromium until the screenshot passes (or the time is up);
    the last screenshot is written to ``out``. Returns (problems, seconds to pass)."""
    from playwright.sync_api import sync_playwright

    t0 = time.monotonic()
    problems = ["no screenshot"]
    previous = None
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(url, timeout=120_000)
            while time.monotonic() - t0 < DATA_TIMEOUT_S:
                time.sleep(3.0)
                png = page.screenshot(timeout=120_000)
                out.write_bytes(png)
                problems = screenshot_problems(png, stacks, whirl_closed)
                panels = panel_pixels(png)
                if not problems and previous is not None and np.array_equal(panels, previous):
                    break  # passes, and all the data is in: the panels no longer change
                previous = panels
        finally:
            browser.close()
    return problems, time.monotonic() - t0


def assert_served_and_ended(
    served: ServedCommand, stacks: int, out: Path, whirl_closed: bool = True
) -> None:
    """The common part: localhost only, the screenshot, and the ports closed at the end."""
    ports = (served.grpc_port, served.web_port)
    try:
        served.wait_for("web viewer:", 60)
        assert listening_addresses(*ports) == {f"127.0.0.1:{p}" for p in ports}
        problems, took = look(served.web_url, stacks, out, whirl_closed)
        assert not problems, f"after {took:.0f} s (screenshot {out}):\n" + "\n".join(problems)
    finally:
        code = served.terminate()
    assert code == 0, served.output()
    deadline = time.monotonic() + 15
    while any(port_open(p) for p in ports) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in ports if port_open(p)], "the served viewer outlived its command"


@pytest.mark.timeout(600)
def test_replay_of_the_sample_in_a_browser(tmp_path: Path) -> None:
    require_browser()
    served = ServedCommand(["replay", str(SAMPLE)])
    out = tmp_path / "live-view.png"
    try:
        served.wait_for("replay done", 120)
    except BaseException:
        served.terminate()
        raise
    assert_served_and_ended(served, stacks=2, out=out)
    figure = os.environ.get("RIG_FIGURE_OUT")
    if figure:
        shutil.copyfile(out, ROOT / figure)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_run_tob_served_in_a_browser(tmp_path: Path) -> None:
    """The quick TOB plan cut to 2 stacks x 2 speeds on the simulated rig (accelerated),
    watched live; the viewer stays up after the run until the command is ended. (The whirl
    is not required to be a closed curve: the run's last 2 s may be the motor stopping.)"""
    require_browser()
    plan = yaml.safe_load(QUICK.read_text())
    plan["stacks"]["n_disks"] = [0, 4]
    plan["speeds_rpm"] = [30.0, 54.0]
    protocol = tmp_path / "tob-2x2.yaml"
    protocol.write_text(yaml.safe_dump(plan))
    served = ServedCommand(
        ["run", "tob", "--protocol", str(protocol), "--out", str(tmp_path / "runs"), "--quiet"]
    )
    try:
        served.wait_for("run done", 600)
    except BaseException:
        served.terminate()
        raise
    assert_served_and_ended(served, stacks=2, out=tmp_path / "run-view.png", whirl_closed=False)
