"""Shared pieces of the socketcan tests (``tests/test_socketcan_*.py``, marker ``socketcan``).

They run on a real SocketCAN ``vcan0``: on a lab PC directly, on the build machines inside the
QEMU guest of ``tools/vcan_guest.py`` (``make test-vcan``). This module gives:

- :func:`require_vcan0`: skip without ``vcan0``, but FAIL under ``CI=true``;
- a pytest plugin (load it with ``-p tests.socketcan_support``; the fixture
  :func:`socketcan_ci_guard`, imported into every socketcan test module, also registers it):
  with ``CI=true`` a skipped ``socketcan`` test is reported as a failure;
- :class:`Candump` (``candump -L`` to a file, read back with python-can's log reader),
  :func:`cansend`, :class:`SimulatedRigProcess` (``rig sim --bus socketcan:vcan0 --realtime``
  as a separate process) and small bus helpers.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import pytest

PROJECT_DIR = Path(__file__).resolve().parent.parent
VCAN = "vcan0"
BUS_SPEC = f"socketcan:{VCAN}"
#: Inside the TCG guest Python runs ~15-30x slower than on the host: scale waits with this.
IN_GUEST = os.environ.get("VCAN_GUEST") == "1"
SLOWDOWN = 20.0 if IN_GUEST else 1.0
#: candump filter: every data frame and every error frame.
CANDUMP_ALL = f"{VCAN},0:0,#FFFFFFFF"
HEARTBEAT_IDS = frozenset(range(0x701, 0x708))


def ci_requires_socketcan() -> bool:
    """Under CI the socketcan tests must run: a skip is a failure."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def vcan0_exists() -> bool:
    return Path(f"/sys/class/net/{VCAN}").exists()


def require_vcan0() -> None:
    """Skip the test without vcan0 (fail under CI=true) and say how to get one."""
    if vcan0_exists():
        return
    how = ("no vcan0 here: run make test-vcan (QEMU guest), or on a lab PC "
           "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0")
    if ci_requires_socketcan():
        pytest.fail(f"CI=true and {how}", pytrace=False)
    pytest.skip(how)


def require_tool(name: str) -> str:
    """Path of a can-utils / iproute2 tool; skip without it (fail under CI=true)."""
    path = shutil.which(name)
    if path is None:
        message = f"{name} not found (apt-get install can-utils iproute2)"
        if ci_requires_socketcan():
            pytest.fail(f"CI=true and {message}", pytrace=False)
        pytest.skip(message)
    return path


# --------------------------------------------------------------------------------------------
# The CI guard: a skipped socketcan test fails the run under CI=true.


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if not (report.skipped and ci_requires_socketcan()):
        return
    if hasattr(report, "wasxfail") or item.get_closest_marker("socketcan") is None:
        return
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"socketcan test skipped under CI=true (it must run): {reason}"


@pytest.fixture(scope="session", autouse=True)
def socketcan_ci_guard(request: pytest.FixtureRequest) -> None:
    """Register this module as a plugin (when ``-p tests.socketcan_support`` did not)."""
    manager = request.config.pluginmanager
    module = sys.modules[__name__]
    if not manager.is_registered(module):
        manager.register(module, "socketcan_support_guard")


# --------------------------------------------------------------------------------------------
# Buses and tools


def open_vcan(**kwargs: Any) -> can.BusABC:
    """A python-can socketcan bus on vcan0 (``ignore_config=True``)."""
    return can.Bus(interface="socketcan", channel=VCAN, ignore_config=True, **kwargs)


def collect(bus: can.BusABC, duration_s: float) -> list[can.Message]:
    """Every frame received on ``bus`` for ``duration_s`` of wall time."""
    frames: list[can.Message] = []
    end = time.monotonic() + duration_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.2))
        if msg is not None:
            frames.append(msg)
    return frames


def wait_for_frame(bus: can.BusABC, ids: frozenset[int] | set[int], timeout_s: float
                   ) -> can.Message | None:
    """The first frame with an id in ``ids`` within ``timeout_s``, else None."""
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.5))
        if msg is not None and msg.arbitration_id in ids and not msg.is_error_frame:
            return msg
    return None


def cansend(frame: str) -> None:
    """``cansend vcan0 <frame>`` (e.g. ``080#0102...``); raises on failure."""
    subprocess.run([require_tool("cansend"), VCAN, frame], check=True, timeout=30,
                   capture_output=True)


def cansend_format(msg: can.Message) -> str:
    """A python-can message in cansend/candump ``ID#DATA`` syntax."""
    width = 8 if msg.is_extended_id else 3
    return f"{msg.arbitration_id:0{width}X}#{bytes(msg.data).hex().upper()}"


class Candump:
    """``candump -L`` of vcan0 (data and error frames) into a file, while the context lasts.

    Entering waits until candump is receiving (a marker frame sent on the bus comes back in its
    line-buffered output); :attr:`frames` is the capture read back with ``can.LogReader``."""

    MARKER_ID = 0x7FF

    def __init__(self, path: Path, filters: str = CANDUMP_ALL) -> None:
        self.path = path
        self.filters = filters
        self._proc: subprocess.Popen[bytes] | None = None
        self.frames: list[can.Message] = []

    def __enter__(self) -> "Candump":
        candump = require_tool("candump")
        stdbuf = shutil.which("stdbuf")
        argv = [candump, "-L", self.filters]
        if stdbuf is not None:
            argv = [stdbuf, "-oL", *argv]
        self._out = self.path.open("wb")
        self._proc = subprocess.Popen(argv, stdout=self._out, stderr=subprocess.PIPE)
        marker = can.Message(arbitration_id=self.MARKER_ID, data=b"\xca\xfe",
                             is_extended_id=False)
        with open_vcan() as bus:
            end = time.monotonic() + 10 * SLOWDOWN
            while time.monotonic() < end:
                bus.send(marker)
                time.sleep(0.05)
                if b"7FF#CAFE" in self.path.read_bytes():
                    break
            else:
                self.stop()
                raise RuntimeError(f"candump did not start capturing within {10 * SLOWDOWN} s")
        return self

    def stop(self) -> list[can.Message]:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc is not None:
            self._proc.stderr.close()  # type: ignore[union-attr]
            self._out.close()
            self._proc = None
            self.frames = [msg for msg in can.LogReader(str(self.path))
                           if msg.arbitration_id != self.MARKER_ID or msg.is_error_frame]
        return self.frames

    def __exit__(self, *exc: object) -> None:
        self.stop()


# --------------------------------------------------------------------------------------------
# The simulated rig as its own process


def rig_executable() -> list[str]:
    """How to run the ``rig`` CLI of this interpreter's environment."""
    script = Path(sys.executable).with_name("rig")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "rig.cli"]


class SimulatedRigProcess:
    """``rig sim --bus socketcan:vcan0 --realtime`` started as a separate process.

    Entering waits until the simulated rig's heartbeats are on vcan0; leaving stops it with
    SIGINT (then SIGTERM, SIGKILL) and keeps its output in :attr:`output`."""

    def __init__(self, *extra_args: str, ready_timeout_s: float | None = None) -> None:
        self.argv = [*rig_executable(), "sim", "--bus", BUS_SPEC, "--realtime", *extra_args]
        self.ready_timeout_s = ready_timeout_s or 30.0 * SLOWDOWN
        self.proc: subprocess.Popen[str] | None = None
        self.output = ""
        self.startup_s = 0.0
        self._lines: list[str] = []

    def __enter__(self) -> "SimulatedRigProcess":
        start = time.monotonic()
        self.proc = subprocess.Popen(self.argv, cwd=PROJECT_DIR, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        reader = threading.Thread(target=self._read, daemon=True)
        reader.start()
        with open_vcan() as bus:
            end = time.monotonic() + self.ready_timeout_s
            while time.monotonic() < end:
                if self.proc.poll() is not None:
                    break
                if wait_for_frame(bus, HEARTBEAT_IDS, 1.0) is not None:
                    self.startup_s = time.monotonic() - start
                    return self
        self.stop()
        raise RuntimeError(f"{' '.join(self.argv)} not on {VCAN} within "
                           f"{self.ready_timeout_s:.0f} s (exit {self.proc.returncode}):\n"
                           f"{self.output[-3000:]}")

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.append(line)

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive:
            assert self.proc is not None
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """Stop the process (SIGINT, then SIGTERM, SIGKILL); its exit status."""
        if self.proc is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s * (3 if IN_GUEST else 1))
            except subprocess.TimeoutExpired:
                continue
        self.output = "".join(self._lines)
        return self.proc.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_rig(args: Sequence[str], timeout_s: float, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    """Run one ``rig`` command to its end in the project directory; output captured."""
    return subprocess.run([*rig_executable(), *args], cwd=PROJECT_DIR, capture_output=True,
                          text=True, timeout=timeout_s, check=False, **kwargs)
