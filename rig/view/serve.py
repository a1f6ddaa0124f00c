"""How a served web viewer ends: with the command that serves it.

The ``serve`` sink of :class:`rig.view.liveview.LiveView` runs the rerun server (gRPC and the
web viewer, 127.0.0.1 only) as a child process; ``LiveView.close()`` stops it. A command that
serves (``rig replay --serve``, ``rig run tob --serve``) runs inside :func:`stop_on_signals`,
so SIGTERM and SIGHUP end it like Ctrl-C: its ``finally`` blocks run and close the view. The
server also gets SIGTERM from the kernel if the command dies without cleaning up (SIGKILL):
see ``PR_SET_PDEATHSIG`` in the liveview module.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


@contextmanager
def stop_on_signals(
    signals: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGHUP),
) -> Iterator[None]:
    """Within: these signals raise KeyboardInterrupt in the main thread (off the main
    thread: nothing changes). The previous handlers come back on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _interrupt) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def wait_until_interrupted(message: str, out: TextIO | None = None) -> None:
    """Print ``message`` and wait for Ctrl-C (or, inside :func:`stop_on_signals`, SIGTERM)."""
    print(message, file=out or sys.stderr, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
