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


class Signalled:
    """Which signal ended the body of :func:`stop_on_signals` (None: none)."""

    def __init__(self) -> None:
        self.signal: signal.Signals | None = None


@contextmanager
def stop_on_signals(
    signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP),
) -> Iterator[Signalled]:
    """Within: these signals raise KeyboardInterrupt in the main thread (off the main
    thread: nothing changes) and are remembered. The previous handlers come back on exit."""
    state = Signalled()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def interrupt(signum: int, frame: Any) -> None:
        state.signal = signal.Signals(signum)
        raise KeyboardInterrupt(f"signal {state.signal.name}")

    previous = {s: signal.signal(s, interrupt) for s in signals}
    try:
        yield state
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextmanager
def served_view(
    name: str, grpc_port: int, web_port: int, *, done: str = "done", out: TextIO | None = None
) -> Iterator[Any]:
    """A :class:`rig.view.liveview.LiveView` on the ``serve`` sink for a command's body; when
    the body is over the viewer stays up until Ctrl-C, SIGTERM or SIGHUP (unless one of them
    already ended the body), then the view and its server are closed."""
    from rig.errors import RigError
    from rig.view.liveview import LiveView

    out = out or sys.stderr
    with stop_on_signals() as signalled:
        view = LiveView(name, sink="serve", grpc_port=grpc_port, web_port=web_port)
        try:
            if not view.enabled:
                raise RigError(view.warning or "the live view could not start")
            print(f"web viewer: {view.web_url}  (Ctrl-C to stop)", file=out, flush=True)
            yield view
            view.send()
            if signalled.signal is None:
                wait_until_interrupted(
                    f"{done}; web viewer still at {view.web_url}  (Ctrl-C to stop)", out
                )
        finally:
            view.close()


def wait_until_interrupted(message: str, out: TextIO | None = None) -> None:
    """Print ``message`` and wait for Ctrl-C (or, inside :func:`stop_on_signals`, SIGTERM)."""
    print(message, file=out or sys.stderr, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
