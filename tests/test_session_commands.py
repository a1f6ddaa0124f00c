"""rig check, rig monitor, rig bus-load."""

from __future__ import annotations

import json
import uuid

import pytest

from rig.cli import main
from rig.commands.bus_load import MAX_TOTAL_LOAD, bus_load, worst_case_bits
from rig.commands.check import check_session
from rig.session.core import Session
from tests.conftest import FakeRig
from tests.test_drivers_suite import _simulated_rig_available


def test_worst_case_bits_closed_form():
    # Davis et al. 2007: 8 data bytes, 11-bit id -> 135 bits; 0 bytes -> 55 bits
    assert worst_case_bits(8) == 135
    assert worst_case_bits(0) == 55
    assert worst_case_bits(2) == 75
    assert worst_case_bits(8, extended=True) == 160
    with pytest.raises(ValueError):
        worst_case_bits(9)


def test_bus_load_of_the_rig_is_within_the_design_limit(db, rig_config):
    report = bus_load(db, rig_config.bitrate_bps)
    by_name = {m["name"]: m for m in report["messages"]}
    assert by_name["DYN_FZMZ"]["rate_hz"] == 1000.0
    assert by_name["DYN_FZMZ"]["load"] == pytest.approx(1000 * 135 / 1e6)
    # independent recomputation from the cycle times
    total = sum(1000.0 / m.cycle_time * worst_case_bits(m.length) for m in db.messages) / 1e6
    assert report["total_load"] == pytest.approx(total)
    assert report["total_load"] <= MAX_TOTAL_LOAD
    assert report["ok"]
    assert {m["name"] for m in report["messages"]} == {m.name for m in db.messages}


def test_bus_load_cli_json_and_limit(capsys):
    assert main(["bus-load", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"messages", "total_load"}
    assert set(out["messages"][0]) >= {"name", "id", "rate_hz", "bits_per_frame", "load"}
    assert main(["bus-load", "--bitrate", "500000", "--json"]) == 1  # 105 %: over the limit
    capsys.readouterr()


def test_check_passes_on_a_healthy_rig(rig_config):
    with Session("sim", config=rig_config, control=False,
                 rig_factory=lambda *a: FakeRig(*a)) as s:
        report = check_session(s, 1.0)
    assert report["ok"], report
    assert set(report["nodes"]) == set(rig_config.devices)
    dyn = report["nodes"]["dynamometer"]
    assert dyn["present"] and dyn["expected_hz"] == 1000.0
    assert dyn["rate_hz"] == pytest.approx(1000.0)
    for node in report["nodes"].values():
        assert set(node) >= {"present", "rate_hz", "expected_hz", "lost", "out_of_range"}


def test_check_fails_on_a_silent_node_and_lost_frames(rig_config):
    class Faulty(FakeRig):
        def _send(self, message):
            if message.name == "DYN_FZMZ" and self._tick_us % 7000 == 0:
                self._counters[message.name] = (self._counters[message.name] + 1) % 256
                return  # dropped frame
            super()._send(message)

    def factory(*a):
        rig = Faulty(*a)
        rig.drop = {"LVDT", "HB_LVDT"}
        return rig

    with Session("sim", config=rig_config, control=False, rig_factory=factory) as s:
        report = check_session(s, 1.0)
    assert not report["ok"]
    nodes = report["nodes"]
    assert not nodes["lvdt"]["present"] and not nodes["lvdt"]["ok"]
    assert nodes["dynamometer"]["lost"] > 100 and not nodes["dynamometer"]["ok"]
    assert nodes["top_encoder"]["ok"]


def test_check_cli_on_an_empty_bus_and_on_a_bus_that_cannot_open(capsys):
    assert main(["check", "--bus", f"virtual:{uuid.uuid4().hex}", "--duration", "0.2",
                 "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and not out["nodes"]["motor"]["present"]
    assert main(["check", "--bus", "socketcan:vcan0"]) == 2
    err = capsys.readouterr().err
    assert "socketcan:vcan0" in err and "errno 97" in err and err.count("\n") == 1
    assert main(["check", "--bus", "virtual:x", "--fault", "silent@1"]) == 2
    assert "--fault" in capsys.readouterr().err


def test_monitor_json_snapshot(capsys):
    assert main(["monitor", "--bus", f"virtual:{uuid.uuid4().hex}", "--duration", "0.3",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["devices"]) >= {"motor", "dynamometer", "lvdt"}
    assert out["devices"]["dynamometer"]["stale"] is True


def test_monitor_table_on_a_running_rig(rig_config, capsys, monkeypatch):
    import rig.commands.check as check_cmd

    monkeypatch.setattr(check_cmd, "open_listening_session", lambda args, **kw: Session(
        "sim", config=rig_config, control=False, rig_factory=lambda *a: FakeRig(*a)))
    import rig.commands.monitor as monitor_cmd

    monkeypatch.setattr(monitor_cmd, "open_listening_session", check_cmd.open_listening_session)
    assert main(["monitor", "--bus", "sim", "--duration", "0.6", "--refresh-hz", "5"]) == 0
    out = capsys.readouterr().out
    assert "dynamometer" in out and "fz_N" in out


@pytest.mark.skipif(not _simulated_rig_available(), reason="sim.rig.SimulatedRig not there yet")
def test_monitor_on_the_built_in_sim_in_real_time(capsys):
    assert main(["monitor", "--bus", "sim", "--duration", "0.8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    dyn = out["devices"]["dynamometer"]
    assert dyn["frames"] > 200 and dyn["readings"]["fz_N"] > 0
    assert dyn["rate_hz"] == pytest.approx(1000.0, rel=0.3)


@pytest.mark.skipif(not _simulated_rig_available(), reason="sim.rig.SimulatedRig not there yet")
def test_check_cli_on_the_built_in_sim(capsys):
    code = main(["check", "--bus", "sim", "--duration", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["ok"], out


@pytest.mark.skipif(not _simulated_rig_available(), reason="sim.rig.SimulatedRig not there yet")
def test_check_cli_fails_on_an_injected_fault(capsys):
    code = main(["check", "--bus", "sim", "--duration", "1.5", "--fault", "silent_node@0.5",
                 "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and not out["ok"]
    bad = [name for name, node in out["nodes"].items() if not node["ok"]]
    assert bad and all(out["nodes"][name]["lost"] > 0 for name in bad)
