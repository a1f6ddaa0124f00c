"""Shared pieces of the socketcan tests (``tests/test_socketcan_*.py``, marker ``socketcan``).

They run on a real SocketCAN ``vcan0``: on a lab PC directly, on the build machines inside the
QEMU guest of ``tools/vcan_guest.py`` (``make test-vcan``). This module gives:

- :func:`require_vcan0`: skip without ``vcan0``, but FAIL under ``CI=true``;
- a pytest plugin (load it with ``-p tests.socketcan_support``; the fixture
  :func:`socketcan_ci_guard`, imported into every socketcan test module, also registers it):
  with ``CI=true`` a skipped ``socketcan`` test is reported as a failure;
- :class:`Candump` (``candump -L`` to a file, read back with python-can's log reader),
  :func:`cansend`, :class:`SimulatedRigProcess` (``rig sim --bus socketcan:vcan0 --realtime
  --control stdin`` as a separate process) and small bus helpers.
"""

from __future__ import annotations

import os
import re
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


#: Receive buffer of the tests' sockets: in the guest the receiving Python is slow and the
#: simulated rig sends in bursts; the default (~200 KiB, ~250 frames) would overflow.
RECEIVE_BUFFER_BYTES = 8 * 1024 * 1024


def enlarge_receive_buffer(bus: can.BusABC, size: int = RECEIVE_BUFFER_BYTES) -> None:
    """Grow a socketcan bus's receive buffer (SO_RCVBUFFORCE as root, else SO_RCVBUF)."""
    import socket

    sock = getattr(bus, "socket", None)
    if sock is None:
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, 33, size)  # SO_RCVBUFFORCE
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


def open_vcan(**kwargs: Any) -> can.BusABC:
    """A python-can socketcan bus on vcan0 (``ignore_config=True``, large receive buffer)."""
    bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True, **kwargs)
    enlarge_receive_buffer(bus)
    return bus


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


CAN_ERR_FLAG = 0x20000000
CAN_RTR_FLAG = 0x40000000
CAN_EFF_MASK = 0x1FFFFFFF


DROPCOUNT = re.compile(r"DROPCOUNT: dropped (\d+) CAN frames? on '[^']*' socket")


def candump_drops(path: Path) -> int:
    """Frames ``candump -d`` reported lost in its socket queue (its ``DROPCOUNT:`` lines)."""
    return sum(int(m.group(1)) for m in DROPCOUNT.finditer(path.read_text()))


def parse_candump_log(path: Path) -> list[can.Message]:
    """Frames of a ``candump -L`` file (``(ts) iface ID#DATA``, ``ID#R``, 8-digit ids extended,
    ``2xxxxxxx`` error frames; ``DROPCOUNT:`` lines of ``-d`` skipped, see
    :func:`candump_drops`). Written here rather than taken from python-can, whose reader only
    knows bus-error error frames."""
    frames: list[can.Message] = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or DROPCOUNT.match(line):
            continue
        try:
            stamp, channel, frame = line.split()
            ident, sep, data = frame.partition("#")
            if not sep or data.startswith("#"):
                raise ValueError("not a classic CAN frame")
            can_id = int(ident, 16)
            extended = len(ident) == 8
            error = extended and bool(can_id & CAN_ERR_FLAG)
            remote = data.startswith("R")
            payload = b"" if remote else bytes.fromhex(data)
        except ValueError as err:
            raise ValueError(f"{path}:{number}: not a candump -L line ({err}): {line!r}") from err
        frames.append(can.Message(
            timestamp=float(stamp.strip("()")), channel=channel,
            arbitration_id=can_id & (CAN_EFF_MASK if extended else 0x7FF),
            is_extended_id=extended and not error, is_error_frame=error,
            is_remote_frame=remote, dlc=len(payload), data=payload))
    return frames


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
        #: frames candump itself lost (its socket queue overflowed; ``-d``), known after stop
        self.dropped = 0

    def __enter__(self) -> Candump:
        candump = require_tool("candump")
        stdbuf = shutil.which("stdbuf")
        argv = [candump, "-L", "-d", "-r", str(RECEIVE_BUFFER_BYTES), self.filters]
        if stdbuf is not None:
            argv = [stdbuf, "-oL", *argv]
        # in the guest the project's tmp_path is on 9p, where a write per line is too slow for
        # candump to keep up with the bus: capture to tmpfs and copy at the end
        shm = Path("/dev/shm")
        self._capture = (shm / f"candump-{os.getpid()}-{id(self)}.log"
                         if IN_GUEST and shm.is_dir() else self.path)
        self._out = self._capture.open("wb")
        self._proc = subprocess.Popen(argv, stdout=self._out, stderr=subprocess.PIPE)
        marker = can.Message(arbitration_id=self.MARKER_ID, data=b"\xca\xfe",
                             is_extended_id=False)
        if not self._wait_for_marker(marker, b"7FF#CAFE", 10 * SLOWDOWN):
            self.stop()
            raise RuntimeError(f"candump did not start capturing within {10 * SLOWDOWN} s")
        return self

    def _wait_for_marker(self, marker: can.Message, text: bytes, timeout_s: float) -> bool:
        """Send ``marker`` until its line (``text``) is in the capture."""
        with open_vcan() as bus:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                bus.send(marker)
                time.sleep(0.05)
                if text in self._capture.read_bytes():
                    return True
        return False

    def stop(self) -> list[can.Message]:
        if self._proc is not None and self._proc.poll() is None:
            # candump leaves what is still in its socket queue unread when interrupted: wait
            # until an end marker, sent after everything else, has been written
            self._wait_for_marker(can.Message(arbitration_id=self.MARKER_ID, data=b"\xe0\xd0",
                                              is_extended_id=False), b"7FF#E0D0",
                                  10 * SLOWDOWN)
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
            if self._capture != self.path:
                shutil.copyfile(self._capture, self.path)
                self._capture.unlink()
            self.dropped = candump_drops(self.path)
            self.frames = [msg for msg in parse_candump_log(self.path)
                           if msg.arbitration_id != self.MARKER_ID or msg.is_error_frame]
        return self.frames

    def __exit__(self, *exc: object) -> None:
        self.stop()


# --------------------------------------------------------------------------------------------
# The rig's clock, the simulated rig as its own process, the session API over vcan0

#: Simulated seconds per wall-clock second. 1 (real time) on a lab PC; in the TCG guest the
#: rig runs slower than the wall clock (Python there is 15-30x slower than on the host and
#: cannot produce or decode the rig's ~3900 frames/s in real time). ``VCAN_TIME_SCALE`` sets it.
TIME_SCALE = float(os.environ.get("VCAN_TIME_SCALE", "0.15" if IN_GUEST else "1"))


class RigClock:
    """Wall clock times :data:`TIME_SCALE`: ``now()`` in rig seconds (from :data:`RIG_EPOCH_S`
    at the clock's creation), ``sleep(dt)`` sleeps ``dt / scale`` wall seconds, ``to_rig(t)``
    maps a receive timestamp onto this clock."""

    #: Rig time at the clock's creation: small, so sample-time differences keep full float
    #: precision (epoch seconds resolve only 2.4e-7 s).
    RIG_EPOCH_S = 1000.0

    def __init__(self, scale: float = TIME_SCALE) -> None:
        self.scale = scale
        self.wall0 = time.time()

    def to_rig(self, wall_s: float) -> float:
        return self.RIG_EPOCH_S + (wall_s - self.wall0) * self.scale

    def now(self) -> float:
        return self.to_rig(time.time())

    def sleep(self, dt_s: float) -> None:
        time.sleep(max(0.0, dt_s) / self.scale)


class RigTimeListener(can.Listener):
    """Hands every frame to ``targets`` (in order) with its receive time mapped onto the rig's
    clock."""

    def __init__(self, targets: Sequence[can.Listener], clock: RigClock) -> None:
        self.targets = list(targets)
        self.clock = clock

    def on_message_received(self, msg: can.Message) -> None:
        msg.timestamp = self.clock.to_rig(msg.timestamp)
        for target in list(self.targets):
            target.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        for target in self.targets:
            target.on_error(exc)

    def stop(self) -> None:
        for target in self.targets:
            target.stop()


def scaled_wall_clock(rig_clock: RigClock, check: Any = None) -> Any:
    """A :class:`rig.session.clock.WallClock` that runs on ``rig_clock`` (now, sleep and tick hooks)."""
    from rig.session.clock import WallClock

    class ScaledWallClock(WallClock):
        def now(self) -> float:
            return rig_clock.now()

        def sleep(self, dt_s: float) -> None:
            super().sleep(max(0.0, dt_s) / rig_clock.scale)

    return ScaledWallClock(check)


def rig_executable() -> list[str]:
    """How to run the ``rig`` CLI of this interpreter's environment."""
    script = Path(sys.executable).with_name("rig")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "rig.cli"]


_warm = False


def warm_simulated_rig() -> None:
    """Import the simulated rig and load its compiled kernel in this process, once, so that
    forked children start at once (the imports and the kernel load are slow in the TCG guest)."""
    global _warm
    if _warm:
        return
    import rig.cli
    import rig.commands.sim
    from rig.config.rig import load_rig_config
    from rig.config.sim import load_plant_config
    from sim.rig import SimulatedRig

    rig.cli.build_parser(only="sim")

    config = load_rig_config()
    with can.Bus(interface="virtual", channel=f"warm-{os.getpid()}", ignore_config=True) as bus:
        sim = SimulatedRig(bus, config.load_dbc(), config.raw, load_plant_config(), seed=0)
        sim.advance(0.002)
        sim.close()
    _warm = True


class ForkedProcess:
    """A child process forked from this one running ``main(argv)`` (the Popen methods the
    tests use). Forking skips the child's interpreter start-up and imports (slow in the TCG
    guest: the whole guest suite took 229 s with them, 208 s without)."""

    def __init__(self, main: Any, argv: Sequence[str]) -> None:
        in_r, in_w = os.pipe()
        out_r, out_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            code = 1
            try:
                os.dup2(in_r, 0)
                os.dup2(out_w, 1)
                os.dup2(out_w, 2)
                for fd in (in_r, in_w, out_r, out_w):
                    os.close(fd)
                sys.stdin = open(0, encoding="utf-8", closefd=False)
                sys.stdout = sys.stderr = open(1, "w", buffering=1,
                                               encoding="utf-8", closefd=False)
                for sig in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(sig, signal.SIG_DFL)
                code = int(main(list(argv)) or 0)
            except BaseException:
                import traceback

                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(in_r)
        os.close(out_w)
        self.pid = pid
        self.stdin = open(in_w, "w", buffering=1, encoding="utf-8")
        self.stdout = open(out_r, encoding="utf-8")
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


#: Fork the simulated rig from the test process (no second interpreter start-up) in the guest.
FORK_SIM = os.environ.get("VCAN_FORK_SIM", "1" if IN_GUEST else "0") == "1"


class SimulatedRigProcess:
    """``rig sim --bus socketcan:vcan0 --realtime --control stdin`` as a separate process, paced
    at :data:`TIME_SCALE` (``--time-scale``; 1 on a lab PC). With :data:`FORK_SIM` (in the
    guest) the process is forked from the test process and runs ``rig.cli.main`` there,
    which skips a new interpreter's start-up and imports in the slow TCG guest; otherwise it is
    the ``rig`` console script. Entering waits for its ``running`` line and its heartbeats on
    vcan0; leaving stops it with SIGINT (then SIGTERM, SIGKILL). ``set_disk_stack(n)`` is the
    operator's action, sent as a ``--control`` command."""

    def __init__(self, *extra_args: str, time_scale: float = TIME_SCALE,
                 ready_timeout_s: float | None = None) -> None:
        # --max-lag: catch up at most 50 ms of rig time (0.33 s of wall time at 0.15) before
        # the schedule slips; well inside the drive's 0.2 s heartbeat watchdog
        self.cli_args = ["sim", "--bus", BUS_SPEC, "--realtime", "--time-scale", f"{time_scale:g}",
                         "--max-lag", f"{0.05 / time_scale:g}", "--control", "stdin",
                         "--stack", "0", *extra_args]
        self.argv = [*rig_executable(), *self.cli_args]
        self.time_scale = time_scale
        self.ready_timeout_s = ready_timeout_s or 30.0 * SLOWDOWN
        self.proc: subprocess.Popen[str] | None = None
        self.output = ""
        self.startup_s = 0.0
        self._lines: list[str] = []
        self._new_line = threading.Condition()

    def __enter__(self) -> SimulatedRigProcess:
        start = time.monotonic()
        if FORK_SIM:
            warm_simulated_rig()
            import rig.cli

            self.proc = ForkedProcess(rig.cli.main, self.cli_args)  # type: ignore[assignment]
        else:
            self.proc = subprocess.Popen(self.argv, cwd=PROJECT_DIR, stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         text=True, bufsize=1)
        threading.Thread(target=self._read, daemon=True).start()
        try:
            self.wait_for_line("rig sim: running", self.ready_timeout_s)
            with open_vcan() as bus:
                if wait_for_frame(bus, HEARTBEAT_IDS, 5.0 / self.time_scale) is None:
                    raise RuntimeError("no heartbeat on vcan0")
        except RuntimeError as err:
            self.stop()
            raise RuntimeError(f"{' '.join(self.argv)}: {err} (exit {self.proc.returncode}):"
                               f"\n{self.output[-3000:]}") from None
        self.startup_s = time.monotonic() - start
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._new_line:
                self._lines.append(line)
                self._new_line.notify_all()

    def wait_for_line(self, prefix: str | tuple[str, ...], timeout_s: float, after: int = 0) -> str:
        """The first output line (from index ``after``) starting with ``prefix`` (or one of)."""
        end = time.monotonic() + timeout_s
        with self._new_line:
            while True:
                for line in self._lines[after:]:
                    if line.startswith(prefix):
                        return line
                left = end - time.monotonic()
                if left <= 0 or (self.proc is not None and self.proc.poll() is not None):
                    self.output = "".join(self._lines)
                    raise RuntimeError(f"no '{prefix}' line within {timeout_s:.0f} s")
                self._new_line.wait(min(left, 0.5))

    def command(self, line: str, ack: str, timeout_s: float = 10.0) -> None:
        """Send one control line and wait for its acknowledgement."""
        assert self.proc is not None and self.proc.stdin is not None
        after = len(self._lines)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.wait_for_line((ack, "rig sim: control error"), timeout_s * SLOWDOWN, after)
        if not answer.startswith(ack):
            raise RuntimeError(f"rig sim refused {line!r}: {answer.strip()}")

    def set_disk_stack(self, n_disks: int) -> None:
        self.command(f"stack {n_disks}", f"rig sim: stack {n_disks}")

    def pause(self) -> None:
        """Stop sending (simulated time stands still) until :meth:`resume`."""
        self.command("pause", "rig sim: paused")

    def resume(self) -> None:
        self.command("resume", "rig sim: resumed")

    def add_fault(self, spec: str) -> None:
        """Inject a fault; ``NAME@+T...`` is T simulated seconds from now."""
        self.command(f"fault {spec}", "rig sim: fault")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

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
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        self.output = "".join(self._lines)
        return self.proc.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()


#: Staleness on the slowed guest clock: the guest's receiving Python can lag the bus by up to
#: two seconds of wall time when the CI host is busy (0.3 s of rig time at scale 0.15; at 0.1 s
#: a CI run saw the motor stale in the error-frame test).
SLOWED_STALE_PERIODS = 10
SLOWED_STALE_MIN_S = 0.3


def slowed_rig_config(raw: dict[str, Any]) -> dict[str, Any]:
    """rig.yaml with the staleness bounds of :data:`SLOWED_STALE_PERIODS` (guest only)."""
    import copy

    slowed = copy.deepcopy(raw)
    slowed["stale_periods"] = max(int(raw.get("stale_periods", 5)), SLOWED_STALE_PERIODS)
    for device in slowed.get("devices", {}).values():
        device["stale_min_s"] = max(float(device.get("stale_min_s", 0.05)), SLOWED_STALE_MIN_S)
    return slowed


class VcanRig:
    """The session API the driver suite, the TOB runner and the tests use (``drivers``,
    ``motor``, ``db``, ``clock``, ``sleep``, ``now``, ``add_listener``, ``set_disk_stack``,
    ``sim``) over socketcan:vcan0 with the simulated rig in another process.

    At :data:`TIME_SCALE` 1 it is a plain :class:`rig.session.core.Session` (the code path a lab PC
    uses). Below 1 it builds the same parts (``open_bus``, ``DriverSet``, one ``can.Notifier``,
    ``send_periodic`` heartbeat) with frame receive times mapped onto the slowed rig clock."""

    def __init__(self, sim: SimulatedRigProcess | None, config: Any = None,
                 control: bool = True) -> None:
        from drivers import DriverSet
        from rig.config.rig import load_rig_config
        from rig.session.bus import open_bus
        from rig.session.core import Session

        self.sim = sim
        self.config = config if config is not None else load_rig_config()
        self.db = self.config.load_dbc()
        self.rig_clock = RigClock(sim.time_scale if sim is not None else TIME_SCALE)
        self.session: Any = None
        self.notifier: can.Notifier | None = None
        self.spec = BUS_SPEC
        self.mode = "realtime"
        if self.rig_clock.scale == 1.0:
            self.session = Session(BUS_SPEC, config=self.config, db=self.db, control=control)
            self.drivers = self.session.drivers
            self.bus = self.session.bus
            enlarge_receive_buffer(self.bus)
            self.notifier = self.session.notifier
            self.clock = self.session.clock
            if control:
                self.clear_motor_fault()
            return
        self.clock = scaled_wall_clock(self.rig_clock, self._check_notifier)
        self.bus = open_bus(BUS_SPEC)
        enlarge_receive_buffer(self.bus)
        try:
            self.drivers = DriverSet.from_config(self.bus, self.db, slowed_rig_config(
                self.config.raw))
            self._listener = RigTimeListener([self.drivers], self.rig_clock)
            self.notifier = can.Notifier(self.bus, [self._listener], timeout=0.05)
            if control:
                self.drivers.motor.start_heartbeat()
        except BaseException:
            self.close()
            raise
        if control:
            self.clear_motor_fault()

    def clear_motor_fault(self, timeout_s: float = 2.0) -> None:
        """Reset a fault the drive latched before (e.g. its heartbeat watchdog after a test
        that stopped commanding) and wait until it reports none, as an operator would."""
        end = self.now() + timeout_s
        next_reset = self.now()
        while self.now() < end:
            latest = self.motor.latest
            if latest is not None and latest.fault_code == 0:
                return
            if self.now() >= next_reset:  # again if the drive missed it (the fault was
                self.motor.reset_fault()  # latched only after the first reset went out)
                next_reset = self.now() + 0.1
            self.sleep(0.02)
        latest = self.motor.latest
        raise RuntimeError(f"the simulated motor kept fault code "
                           f"{None if latest is None else latest.fault_code} after resets "
                           f"for {timeout_s} s")

    @property
    def motor(self) -> Any:
        return self.drivers.motor

    def _check_notifier(self) -> None:
        if self.notifier is not None and self.notifier.exception is not None:
            raise RuntimeError(f"receiving stopped: {self.notifier.exception!r}")

    def add_listener(self, listener: can.Listener, *, include_sent: bool = True) -> None:
        """Like :meth:`rig.session.core.Session.add_listener` (frames on the rig's clock)."""
        if self.session is not None:
            self.session.add_listener(listener, include_sent=include_sent)
            return
        self._listener.targets.append(listener)
        if include_sent:
            def sent(msg: can.Message) -> None:
                copy = can.Message(timestamp=self.rig_clock.to_rig(msg.timestamp),
                                   arbitration_id=msg.arbitration_id, data=msg.data,
                                   is_extended_id=msg.is_extended_id, is_rx=False,
                                   channel=msg.channel)
                listener.on_message_received(copy)

            self.motor.on_sent(sent)

    def remove_listener(self, listener: can.Listener) -> None:
        if self.session is not None:
            self.session.remove_listener(listener)
        elif listener in self._listener.targets:
            self._listener.targets.remove(listener)

    def now(self) -> float:
        return self.clock.now()

    def sleep(self, dt_s: float) -> None:
        self.clock.sleep(dt_s)

    def set_disk_stack(self, n_disks: int) -> None:
        if self.sim is None:
            raise RuntimeError("no simulated rig process to change disks on")
        self.sim.set_disk_stack(n_disks)

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            return
        drivers = getattr(self, "drivers", None)
        if drivers is not None:
            drivers.close()  # the motor's last zero command
        if self.notifier is not None:
            self.notifier.stop()
            self.notifier = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def __enter__(self) -> VcanRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_shared_sim: SimulatedRigProcess | None = None


@pytest.fixture
def vcan_sim(request: pytest.FixtureRequest) -> SimulatedRigProcess:
    """The one simulated rig process of the test session (started on first use, stopped at
    the end; restarted if it died). Tests leave it at rest: motor at zero, no disks."""
    global _shared_sim
    require_vcan0()
    if _shared_sim is None or not _shared_sim.alive:
        sim = SimulatedRigProcess("--seed", "5")
        sim.__enter__()
        _shared_sim = sim
        request.config.add_cleanup(sim.stop)
    return _shared_sim


@pytest.fixture
def quiet_vcan0() -> Iterator[None]:
    """vcan0 without the shared simulated rig's traffic for the test (paused, then resumed)."""
    require_vcan0()
    sim = _shared_sim if _shared_sim is not None and _shared_sim.alive else None
    if sim is not None:
        sim.pause()
    time.sleep(0.2)
    try:
        yield
    finally:
        if sim is not None and sim.alive:
            sim.resume()


def run_rig(args: Sequence[str], timeout_s: float, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    """Run one ``rig`` command to its end in the project directory; output captured."""
    return subprocess.run([*rig_executable(), *args], cwd=PROJECT_DIR, capture_output=True,
                          text=True, timeout=timeout_s, check=False, **kwargs)
