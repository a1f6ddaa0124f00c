"""The operator of a run: the person who changes disk stacks (or the simulated rig doing it),
and the keyboard controls (pause, resume, stop) when stdin is a terminal.
"""

from __future__ import annotations

import os
import select
import sys
import threading
from collections.abc import Callable
from typing import Any, TextIO

from rig.config.plan import StackSpec


def describe_stack(stack: StackSpec) -> str:
    return (
        f"stack {stack.index + 1}: {stack.n_disks} disk(s), nominal WOB "
        f"{stack.wob_nominal_kN:.3f} kN"
    )


class Operator:
    """What the runner asks of whoever stands at the rig. Subclasses override the hooks."""

    name = "operator"

    def change_stack(self, stack: StackSpec) -> None:
        """Put ``stack`` on the BHA (motor stopped). Returns when done."""
        raise NotImplementedError

    def wob_check_failed(self, stack: StackSpec, measured_N: float) -> str:
        """The static WOB is off nominal: ``"retry"``, ``"accept"`` or ``"abort"``."""
        return "abort"

    def reset_spindle(self) -> bool:
        """The spindle is near the end of its travel: reset it. True when it was reset."""
        return False

    def notify(self, text: str) -> None:
        """Tell the operator something (no answer expected)."""

    def confirm_restart(self, reason: str) -> bool:
        """After a trip, with the motor stopped and the hold-off passed: may the motor be
        enabled again? (On the real rig the person at the terminal answers.)"""
        return True

    def close(self) -> None:
        """Release anything held (idempotent)."""


class AutomaticOperator(Operator):
    """The operator of the built-in simulated rig: disk changes are plant actions."""

    name = "automatic"

    def __init__(self, simulated_rig: Any, on_wob_fail: str = "abort") -> None:
        self.simulated_rig = simulated_rig
        self.on_wob_fail = on_wob_fail
        self.notes: list[str] = []

    def change_stack(self, stack: StackSpec) -> None:
        self.simulated_rig.set_disk_stack(stack.n_disks)

    def wob_check_failed(self, stack: StackSpec, measured_N: float) -> str:
        return "accept" if self.on_wob_fail == "warn" else "abort"

    def reset_spindle(self) -> bool:
        reset = getattr(self.simulated_rig, "reset_spindle", None)
        if callable(reset):
            reset()
            return True
        return False

    def notify(self, text: str) -> None:
        self.notes.append(text)


class UnattendedOperator(Operator):
    """Nobody at the rig (e.g. a simulated rig in another process, whose disks this process
    cannot change): disk changes are only logged; the static WOB check decides, per the
    protocol's ``wob_check.on_fail``."""

    name = "unattended"

    def __init__(self, on_wob_fail: str = "abort", out: TextIO | None = None) -> None:
        self.on_wob_fail = on_wob_fail
        self.out = out
        self.notes: list[str] = []

    def change_stack(self, stack: StackSpec) -> None:
        self.notify(f"unattended: {describe_stack(stack)} expected on the BHA")

    def wob_check_failed(self, stack: StackSpec, measured_N: float) -> str:
        return "accept" if self.on_wob_fail == "warn" else "abort"

    def notify(self, text: str) -> None:
        self.notes.append(text)
        if self.out is not None:
            self.out.write(f"[operator] {text}\n")


class KeyboardControl:
    """Single keys from a terminal: ``p`` pause, ``r`` resume, ``q`` stop safely.

    Only active when ``stream`` is a TTY (never in scripts or tests); the terminal is put in
    cbreak mode while it runs and restored by ``close()``. Lines (Enter) are also delivered,
    for the terminal operator's prompts.
    """

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stdin
        self.pause_requested = threading.Event()
        self.stop_requested = threading.Event()
        self._line = threading.Event()
        self._closed = threading.Event()
        self._saved: Any = None
        self._thread: threading.Thread | None = None
        self.active = False
        try:
            self.active = self.stream.isatty()
        except (AttributeError, ValueError):
            self.active = False

    def start(self) -> KeyboardControl:
        if not self.active or self._thread is not None:
            return self
        try:
            import termios
            import tty

            fd = self.stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        except Exception:
            self.active = False
            return self
        self._thread = threading.Thread(target=self._read_keys, name="keyboard", daemon=True)
        self._thread.start()
        return self

    def _read_keys(self) -> None:
        fd = self.stream.fileno()
        while not self._closed.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            key = os.read(fd, 1).decode(errors="ignore")
            if key in ("p", "P", " ") and not self.pause_requested.is_set():
                self.pause_requested.set()
            elif key in ("r", "R", " "):
                self.pause_requested.clear()
            elif key in ("q", "Q"):
                self.stop_requested.set()
            elif key in ("\n", "\r"):
                self._line.set()

    def wait_for_enter(self, keep_alive: Callable[[], None] | None = None) -> None:
        """Block until Enter (calling ``keep_alive`` every 0.1 s, e.g. to keep the bus fed)."""
        self._line.clear()
        while not self._line.wait(0.1):
            if self.stop_requested.is_set():
                raise KeyboardInterrupt
            if keep_alive is not None:
                keep_alive()

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None


class TerminalOperator(Operator):
    """A person at the real rig, prompted on the terminal."""

    name = "terminal"

    def __init__(
        self,
        keyboard: KeyboardControl | None = None,
        out: TextIO | None = None,
        keep_alive: Callable[[], None] | None = None,
        read_line: Callable[[str], str] | None = None,
    ) -> None:
        self.keyboard = keyboard
        self.out = out if out is not None else sys.stderr
        self.keep_alive = keep_alive
        self._read_line = read_line

    def _ask(self, prompt: str) -> str:
        self.out.write(prompt)
        self.out.flush()
        if self._read_line is not None:
            return self._read_line(prompt)
        if self.keyboard is not None and getattr(self.keyboard, "active", False):
            self.keyboard.wait_for_enter(self.keep_alive)
            return ""
        return sys.stdin.readline()

    def change_stack(self, stack: StackSpec) -> None:
        self._ask(
            f"\n[operator] Motor stopped. Put {describe_stack(stack)} on the BHA, lower the bit "
            "onto the rock, then press Enter. "
        )

    def wob_check_failed(self, stack: StackSpec, measured_N: float) -> str:
        answer = self._ask(
            f"\n[operator] Static WOB {measured_N / 1000:.3f} kN is off the nominal "
            f"{stack.wob_nominal_kN:.3f} kN of {describe_stack(stack)}. "
            "[r]etry, [a]ccept or a[b]ort? "
        ).strip().lower()
        return {"r": "retry", "a": "accept"}.get(answer[:1], "abort")

    def reset_spindle(self) -> bool:
        self._ask(
            "\n[operator] The spindle is near the end of its travel. Reset it, then press Enter. "
        )
        return True

    def confirm_restart(self, reason: str) -> bool:
        keys = self._read_line is None and getattr(self.keyboard, "active", False)
        answer = self._ask(
            f"\n[operator] Interlock: {reason}. The motor is stopped and the condition has "
            "cleared. " + ("Press Enter to enable the motor again (q stops the run). " if keys
                           else "Enable the motor again? [y]es, or anything else to abort. ")
        ).strip().lower()
        return keys or answer[:1] == "y"

    def notify(self, text: str) -> None:
        self.out.write(f"\n[operator] {text}\n")
        self.out.flush()
