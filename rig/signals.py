"""SIGTERM and SIGHUP handled like Ctrl-C (systemd stop, a closed SSH session, ``timeout``).

    with stop_signals():
        ...  # a SIGTERM raises Terminated (a KeyboardInterrupt) in the main thread

The first signal raises :class:`Terminated` where the main thread is, exactly as Ctrl-C raises
``KeyboardInterrupt``, so the same ``finally`` blocks bring the motor to zero and finish the
files. Further signals are only noted on stderr: the cleanup they would cut short is what
makes stopping safe; so is a first one that comes inside ``shielded()`` (motor to zero,
finishing the recording and the results), which then ends the command as soon as the shielded
block is over. ``exit_code(err)`` is 128 + the signal number (SIGINT 130, SIGTERM 143, SIGHUP
129).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

SIGNALS = (signal.SIGTERM, signal.SIGHUP)
_shield = {"depth": 0, "pending": 0}


class Terminated(KeyboardInterrupt):
    """A stop signal other than SIGINT, raised like Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_code(err: BaseException) -> int:
    return 128 + int(getattr(err, "signum", signal.SIGINT))


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Cleanup that must finish: a stop signal inside is raised when the block is over."""
    _shield["depth"] += 1
    try:
        yield
    finally:
        _shield["depth"] -= 1
        pending = _shield["pending"]
        if pending and not _shield["depth"]:
            _shield["pending"] = 0
            raise Terminated(pending)


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Install the handlers for the block (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum: int, frame: FrameType | None) -> None:
        if fired:
            sys.stderr.write(f"rig: {signal.Signals(signum).name} again: still stopping "
                             "safely\n")
            return
        fired.append(signum)
        if _shield["depth"]:
            sys.stderr.write(f"rig: {signal.Signals(signum).name}: finishing safely first\n")
            _shield["pending"] = signum
            return
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
