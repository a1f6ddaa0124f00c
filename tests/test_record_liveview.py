"""rig record on the simulated rig and on a virtual bus; the live view: decimation, bounded
memory, failures only warn, the served viewer binds to 127.0.0.1 only."""

from __future__ import annotations

import math
import socket
import subprocess
import threading
import time
import uuid
import warnings
from pathlib import Path

import can
import pytest

from rig.cli import main
from rig.recording.reader import open_recording
from rig.view.liveview import LiveView
from tests.record_helpers import require_simulated_rig

ROOT = Path(__file__).resolve().parents[1]
RERUN = ROOT / ".venv" / "bin" / "rerun"


def test_rig_record_sim(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    require_simulated_rig()
    out = tmp_path / "sim.mcap"
    assert main(["record", "--bus", "sim", "--out", str(out), "--duration", "1.0"]) == 0
    with open_recording(out) as rec:
        summary = rec.summary()
        frames = list(rec.frames())
    # 1 s of the rig's schedule: 2 kHz dynamometer, 4 x 500 Hz encoder/eddy... about 3.9 k frames
    assert 3500 <= summary["frames"] == len(frames) <= 4300
    assert summary["duration_s"] == pytest.approx(1.0, abs=0.02)
    assert summary["channels"]["/devices/dynamometer"]["messages"] == pytest.approx(1000, abs=5)
    assert not any(f.arbitration_id == 0x080 for f in frames)  # no plan: no motor command sent


def test_rig_record_sim_needs_a_duration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    require_simulated_rig()
    assert main(["record", "--bus", "sim", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "--duration" in capsys.readouterr().err


def test_rig_record_a_virtual_bus(tmp_path: Path) -> None:
    """Real-time mode: frames sent by another node on the bus arrive in order, all of them."""
    channel = f"record-test-{uuid.uuid4().hex[:10]}"
    out = tmp_path / "virtual.mcap"
    sent: list[can.Message] = []
    node = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    stop = threading.Event()

    def send() -> None:
        i = 0
        time.sleep(0.3)  # the recorder's bus is open by then
        while not stop.is_set() and i < 400:
            msg = can.Message(
                arbitration_id=0x500 + i % 7, data=i.to_bytes(4, "little"), is_extended_id=False
            )
            node.send(msg)
            sent.append(msg)
            i += 1
            time.sleep(0.001)

    thread = threading.Thread(target=send)
    thread.start()
    try:
        assert (
            main(["record", "--bus", f"virtual:{channel}", "--out", str(out), "--duration", "1.5"])
            == 0
        )
    finally:
        stop.set()
        thread.join()
        node.shutdown()
    with open_recording(out) as rec:
        got = list(rec.frames())
    assert len(sent) == 400
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ]


def test_live_view_failure_only_warns(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.warns(RuntimeWarning, match="live view off"):
        view = LiveView("broken", sink="rrd", rrd_path=blocker / "sub" / "view.rrd")
    assert not view.enabled and view.warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # later calls neither raise nor warn again
        view.sample("dynamometer", object())
        view.event("step_done", 1.0, step=1)
        view.step_result({"bottom_speed_mean_rpm": 1.0, "tob_mean_Nm": 2.0})
        view.close()
        view.close()


class _Sample:
    __slots__ = ("t_s", "speed_rad_s")

    def __init__(self, t_s: float, speed_rad_s: float) -> None:
        self.t_s, self.speed_rad_s = t_s, speed_rad_s


def test_live_view_decimates_and_stays_bounded(tmp_path: Path) -> None:
    view = LiveView(
        "bounded",
        sink="rrd",
        rrd_path=tmp_path / "b.rrd",
        display_rate_hz=100.0,
        send_interval_s=1e9,
        max_buffered=500,
    )
    for k in range(20_000):  # 20 s of a 1 kHz device, never sent
        view.sample("top_encoder", _Sample(k * 1e-3, 1.0))
    series = view._series["speed/top"]
    assert len(series.times) == 500  # bounded
    gaps = [b - a for a, b in zip(series.times, series.times[1:])]
    assert min(gaps) >= 0.01 - 1e-9 and max(gaps) <= 0.011  # 100 Hz of device time
    assert series.values[-1] == pytest.approx(60 / (2 * math.pi))  # rpm
    view.close()
    assert (tmp_path / "b.rrd").stat().st_size > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.skipif(not RERUN.exists(), reason="the rerun CLI is not in .venv/bin")
def test_served_view_listens_on_localhost_only() -> None:
    grpc_port, web_port = _free_port(), _free_port()
    view = LiveView("served", sink="serve", grpc_port=grpc_port, web_port=web_port)
    try:
        assert view.enabled, view.warning
        assert view.url == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        view.sample("top_encoder", _Sample(0.0, 1.0))
        view.send()
        listening = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
        mine = {
            line.split()[3]
            for line in listening.splitlines()
            if line.split()[3].endswith((f":{grpc_port}", f":{web_port}"))
        }
        assert mine == {f"127.0.0.1:{grpc_port}", f"127.0.0.1:{web_port}"}, mine
    finally:
        view.close()
    # the server (the rerun binary under its wrapper) is gone with the view
    time.sleep(0.5)
    left = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
    assert not [line for line in left.splitlines() if line.split()[3].endswith(f":{grpc_port}")]
