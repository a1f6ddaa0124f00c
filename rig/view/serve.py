"""Where the live view is shown, and how a served web viewer ends with its command.

:func:`has_display` says whether a viewer window can be spawned; :func:`start_server` and
:func:`stop_server` run the rerun server of the ``serve`` sink.

The ``serve`` sink of :class:`rig.view.liveview.LiveView` runs the rerun server (gRPC and the
web viewer, 127.0.0.1 only) as a child process; ``LiveView.close()`` stops it. A command that
serves (``rig replay --serve``, ``rig run tob --serve``) runs inside :func:`stop_on_signals`,
so SIGTERM and SIGHUP end it like Ctrl-C: its ``finally`` blocks run and close the view. The
server also gets SIGTERM from the kernel if the command dies without cleaning up (SIGKILL):
see ``PR_SET_PDEATHSIG`` below.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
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


def has_display() -> bool:
    """True where a viewer window can be opened."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def start_server(grpc_port: int, web_port: int) -> tuple[subprocess.Popen[bytes], str, str]:
    """A ``rerun --serve-web --bind 127.0.0.1`` server in its own process group (the
    ``rerun`` script is a wrapper that starts the real binary: the group is stopped
    whole), once its gRPC port accepts connections."""
    exe = _rerun_executable()
    server = subprocess.Popen(
        [
            exe,
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
            "--server-memory-limit",
            "1GiB",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )
    deadline = time.monotonic() + 20.0
    while not _port_open(grpc_port):
        if server.poll() is not None:
            raise RuntimeError(
                f"the rerun server exited at once (code {server.returncode}); "
                f"is port {grpc_port} or {web_port} in use?"
            )
        if time.monotonic() > deadline:
            stop_server(server)
            raise RuntimeError(
                f"the rerun server did not listen on 127.0.0.1:{grpc_port} within 20 s"
            )
        time.sleep(0.1)
    web_url = (
        f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    )
    return server, f"rerun+http://127.0.0.1:{grpc_port}/proxy", web_url


def stop_server(server: subprocess.Popen[bytes] | None) -> None:
    """Stop a server of :func:`start_server` (its whole process group); None: nothing."""
    if server is None:
        return
    try:
        os.killpg(server.pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        server.wait(5)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(server.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        server.wait(5)


def _rerun_executable() -> str:
    """The rerun binary of rerun-sdk (else the ``rerun`` command on PATH)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).with_name("rerun")
        if binary.exists():
            return str(binary)
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        raise RuntimeError("the rerun command (rerun-sdk) was not found")
    return exe


def _die_with_parent() -> None:
    """In the server's child process: SIGTERM when the thread that started it dies (even by
    SIGKILL), so a served viewer never outlives its command. Linux only."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0
