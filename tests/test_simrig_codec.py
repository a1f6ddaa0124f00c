"""The simulated rig's own codec against cantools (the independent reference)."""

from __future__ import annotations

from typing import Any

import cantools
import numpy as np
import pytest

from sim.errors import ConfigError
from sim.rig.codec import build_layouts
from tests.test_simrig_host import SimRigHost


def _random_values(message: Any, rng: np.random.Generator) -> dict[str, float]:
    values = {}
    for sig in message.signals:
        lo = sig.minimum if sig.minimum is not None else 0
        hi = sig.maximum if sig.maximum is not None else 1
        raw_lo = int(np.ceil((lo - sig.offset) / sig.scale))
        raw_hi = int(np.floor((hi - sig.offset) / sig.scale))
        values[sig.name] = int(rng.integers(raw_lo, raw_hi + 1)) * sig.scale + sig.offset
    return values


def test_layout_encode_decodes_with_cantools(db: Any) -> None:
    layouts = build_layouts(db)
    rng = np.random.default_rng(7)
    for message in db.messages:
        layout = layouts[message.name]
        assert layout.frame_id == message.frame_id and layout.length == message.length
        for _ in range(40):
            values = _random_values(message, rng)
            data = layout.encode(values)
            decoded = db.decode_message(message.frame_id, data, decode_choices=False)
            for name, value in values.items():
                assert decoded[name] == pytest.approx(value, abs=1e-9), (message.name, name)
            # and the reverse: cantools' bytes through our decoder
            reference = message.encode(values, strict=True)
            assert reference == data
            ours = layout.decode(reference)
            for name, value in values.items():
                assert ours[name] == pytest.approx(value, abs=1e-9)


def test_to_raw_rounds_to_resolution_and_clamps_to_dbc_range(db: Any) -> None:
    sig = build_layouts(db)["LVDT"].signals["Lvdt_Voltage"]
    assert sig.to_raw(1.2345674) == 1234567
    assert sig.to_raw(1.2345676) == 1234568
    assert sig.to_raw(-3.0) == 0  # LVDT volts cannot go below 0
    assert sig.to_raw(99.0) == sig.raw_max == 16777215


def test_kernel_frames_reencode_to_the_same_bytes(db: Any, rig_raw: dict[str, Any]) -> None:
    """Every frame the compiled kernel packed is exactly what cantools packs from its values."""
    with SimRigHost(db, rig_raw, seed=5, stack=6) as host:
        host.drive(35.0, 1.5)
        seen = set()
        for msg in host.frames:
            message = db.get_message_by_frame_id(msg.arbitration_id)
            values = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False,
                                       scaling=False)
            assert message.encode(values, scaling=False, strict=True) == bytes(msg.data)
            seen.add(message.name)
        assert seen == {m.name for m in db.messages} - {"MOTOR_CMD"}


DBC_BIG_ENDIAN = """VERSION ""
BS_:
BU_: A
BO_ 256 M: 8 A
 SG_ S : 7|16@0+ (1,0) [0|65535] "" A
"""


def test_unsupported_layouts_are_rejected_with_a_config_error() -> None:
    db = cantools.database.load_string(DBC_BIG_ENDIAN, database_format="dbc", strict=True)
    with pytest.raises(ConfigError, match="M.S: expected a little-endian signal"):
        build_layouts(db)
