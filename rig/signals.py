"""SIGTERM and SIGHUP handled like Ctrl-C (systemd stop, a closed SSH session, ``timeout``).

    with stop_signals():
        ...  # a SIGTERM raises Terminated (a KeyboardInterrupt) in the main thread

The first signal raises :class:`Terminated` where the main thread is, exactly as Ctrl-C raises
``KeyboardInterrupt``, so the same ``finally`` blocks bring the motor to zero and finish the
files. Further signals are only noted on stderr: the cleanup they would cut short is what
makes stopping safe. ``exit_code(err)`` is 128 + the signal number (SIGINT 130, SIGTERM 143,
SIGHUP 129).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """A stop signal other than SIGINT, raised like Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_code(err: BaseException) -> int:
    return 128 + int(getattr(err, "signum", signal.SIGINT))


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
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
