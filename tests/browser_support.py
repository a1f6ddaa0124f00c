"""The browser tests' pieces: headless Chromium (Debian's package, driven by playwright's
Python driver; never a downloaded browser), a served rig command, and checks of the screenshot.

- :func:`require_browser`: skip without ``/usr/bin/chromium`` or playwright, but FAIL under
  ``CI=true`` (as ``tests.socketcan_support.require_vcan0`` does for vcan0);
- :class:`ServedCommand`: ``rig ... --serve`` as a subprocess on free ports; its web viewer's
  URL; ended with SIGTERM as a user's shell would;
- :func:`panel_regions` (where each panel of ``rig.view.layout.blueprint()`` is in a
  1600 x 1000 screenshot) and the image checks (:func:`panel_problems`, :func:`ring_coverage`).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("RIG_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1600, "height": 1000}


def ci_requires_browser() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require_browser() -> None:
    """Skip without Chromium or playwright (fail under CI=true), saying how to get them."""
    problems = []
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        problems.append(f"no {CHROMIUM} (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        problems.append("no playwright (pip install -e '.[test]')")
    if not problems:
        return
    how = "browser test not run: " + "; ".join(problems)
    if ci_requires_browser():
        pytest.fail(f"CI=true and {how}", pytrace=False)
    pytest.skip(how)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex(("127.0.0.1", port)) == 0


def listening_addresses(*ports: int) -> set[str]:
    """``address:port`` of the TCP listeners on these ports (from ``ss -ltnH``)."""
    out = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
    wanted = tuple(f":{p}" for p in ports)
    return {line.split()[3] for line in out.splitlines() if line.split()[3].endswith(wanted)}


class ServedCommand:
    """``rig ARGS --serve --grpc-port G --web-port W`` in a subprocess; stderr is collected."""

    def __init__(self, args: Sequence[str], cwd: Path = ROOT) -> None:
        self.grpc_port, self.web_port = free_port(), free_port()
        rig = Path(sys.executable).with_name("rig")
        command = [str(rig), *args, "--serve"]
        command += ["--grpc-port", str(self.grpc_port), "--web-port", str(self.web_port)]
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            command,
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        with self._lock:
            return "\n".join(self.lines)

    def wait_for(self, text: str, timeout_s: float) -> str:
        """The first output line containing ``text`` (fails if the command exits first)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = next((line for line in self.lines if text in line), None)
            if found is not None:
                return found
            if self.proc.poll() is not None:
                time.sleep(0.2)  # the reader's last lines
                pytest.fail(f"the command exited ({self.proc.returncode}):\n{self.output()}")
            time.sleep(0.1)
        pytest.fail(f"no {text!r} within {timeout_s:.0f} s:\n{self.output()}")

    @property
    def web_url(self) -> str:
        return (
            f"http://127.0.0.1:{self.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
            f"{self.grpc_port}%2Fproxy"
        )

    def terminate(self, timeout_s: float = 20.0) -> int:
        """SIGTERM (as a shell's kill) and wait; SIGKILL if it does not end in time."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        return int(self.proc.returncode)


# --------------------------------------------------------------------------------------------
# The screenshot

#: the viewer's top bar and bottom time bar (px at the 1600 x 1000 viewport)
TOP_BAR_PX, BOTTOM_BAR_PX, TITLE_PX = 38, 28, 28


def panel_regions(
    size: tuple[int, int] = (1600, 1000),
) -> dict[str, tuple[int, int, int, int]]:
    """``name -> (x0, y0, x1, y1)`` of each panel's drawing area (title bar excluded), from
    the blueprint's shares: rows 1 : 1 : 1.1, columns 1 : 1 : 1 and 1 : 0.8 : 1.3."""
    w, h = size
    top, bottom = TOP_BAR_PX, h - BOTTOM_BAR_PX
    rows = np.cumsum([0.0, 1.0, 1.0, 1.1]) / 3.1 * (bottom - top) + top
    layout = [
        (("speed", "tob", "wob"), (1.0, 1.0, 1.0)),
        (("spindle", "rop", "orbit"), (1.0, 1.0, 1.0)),
        (("tob_vs_speed", "whirl", "events"), (1.0, 0.8, 1.3)),
    ]
    regions = {}
    for r, (names, shares) in enumerate(layout):
        cols = np.cumsum([0.0, *shares]) / sum(shares) * w
        for c, name in enumerate(names):
            regions[name] = (
                int(cols[c]) + 4,
                int(rows[r]) + TITLE_PX,
                int(cols[c + 1]) - 4,
                int(rows[r + 1]) - 4,
            )
    return regions


def crop(image: np.ndarray, region: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = region
    return image[y0:y1, x0:x1, :3]


def colour_mask(pixels: np.ndarray, colour: Sequence[int], tol: float = 45.0) -> np.ndarray:
    diff = pixels.astype(np.int32) - np.asarray(colour, dtype=np.int32)
    return np.sqrt((diff**2).sum(axis=-1)) <= tol


def dominant(pixels: np.ndarray) -> tuple[tuple[int, ...], float]:
    """The most common colour and the fraction of the pixels it covers."""
    flat = pixels.reshape(-1, pixels.shape[-1])
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    i = int(np.argmax(counts))
    return tuple(int(v) for v in colours[i]), float(counts[i]) / len(flat)


def panel_problems(pixels: np.ndarray, name: str) -> list[str]:
    """Why a panel's drawing area does not look drawn: blank (the background colour nearly
    everywhere) or one colour over most of it (a blob, as the old orbit view was)."""
    problems = []
    background, share = dominant(pixels)
    not_background = ~colour_mask(pixels, background, tol=30.0)
    drawn = float(not_background.mean())
    if drawn < 0.003:
        problems.append(f"{name}: blank ({drawn:.2%} of the area differs from {background})")
    flat = pixels.reshape(-1, 3)[not_background.reshape(-1)]
    if len(flat):
        colour, colour_share = dominant(flat)
        area_share = colour_share * len(flat) / not_background.size
        if area_share > 0.4:
            problems.append(f"{name}: one colour {colour} over {area_share:.0%} of the area")
    if share > 0.5 and background[:3] != (255, 255, 255) and sum(background[:3]) < 600:
        # the background itself may be any colour, but a dark saturated one is a blob
        if max(background) - min(background) > 60:
            problems.append(f"{name}: {share:.0%} of the area is {background}")
    return problems


def ring_coverage(mask: np.ndarray, bins: int = 72) -> tuple[float, float]:
    """How closed the outer curve of ``mask`` pixels is: (the fraction of ``bins`` angles
    around the centre of their bounding box with a pixel near the ring's radius, that radius
    in px). The bounding box, not the centroid: points inside the ring (a spiral as the
    motor stops, a centre mark) would pull a centroid off."""
    ys, xs = np.nonzero(mask)
    if len(xs) < bins:
        return 0.0, 0.0
    cx, cy = (xs.min() + xs.max()) / 2.0, (ys.min() + ys.max()) / 2.0
    r = np.hypot(xs - cx, ys - cy)
    outer = r > 0.6 * r.max()
    radius = float(np.median(r[outer]))
    if radius < 3:
        return 0.0, radius
    on_ring = np.abs(r - radius) <= 0.2 * radius
    angles = np.arctan2(ys[on_ring] - cy, xs[on_ring] - cx)
    hit = np.unique(((angles + np.pi) / (2 * np.pi) * bins).astype(int) % bins)
    return len(hit) / bins, radius
