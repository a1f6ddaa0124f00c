"""Cheap construction of ``can.Message`` objects for the simulated rig's hot path.

python-can's virtual bus delivers a frame by ``copy.deepcopy`` per receiving bus; the generic
``Message.__deepcopy__`` runs the full constructor plus a deep copy of the payload (measured
7.7 us per frame on the development machine, more than everything else the simulated rig does
per frame). :class:`SimFrame` is a ``can.Message`` whose ``__deepcopy__`` builds the same plain
``can.Message`` directly from the slots (about 1 us): receivers get ordinary messages with
their own payload copy, exactly as before. Frames are built the same way, without the
constructor's argument checks (the payloads come from the DBC layouts, always valid).

When the virtual channel has exactly one receiving bus (the usual host side), a copy is not
even needed: :class:`HandedOverFrame` is built fresh for each send and its ``__deepcopy__``
returns itself, so the one receiver gets that object and the sender never touches it again,
which is what a copy would give (measured 2.3 instead of 3.3 us per frame).

If a python-can version adds or renames ``Message`` slots, :data:`FAST_PATH` is False and
plain constructor calls are used instead.
"""

from __future__ import annotations

from typing import Any

from can import Message

_EXPECTED_SLOTS = {
    "__weakref__",
    "arbitration_id",
    "bitrate_switch",
    "channel",
    "data",
    "dlc",
    "error_state_indicator",
    "is_error_frame",
    "is_extended_id",
    "is_fd",
    "is_remote_frame",
    "is_rx",
    "timestamp",
}
FAST_PATH = set(getattr(Message, "__slots__", ())) == _EXPECTED_SLOTS
_new = object.__new__


class SimFrame(Message):
    """A ``can.Message`` with a fast deep copy (what the virtual bus hands each receiver)."""

    __slots__ = ()

    def __deepcopy__(self, memo: Any) -> Message:
        if not FAST_PATH:  # pragma: no cover - depends on the python-can version
            return Message(
                timestamp=self.timestamp,
                arbitration_id=self.arbitration_id,
                is_extended_id=self.is_extended_id,
                is_remote_frame=self.is_remote_frame,
                is_error_frame=self.is_error_frame,
                channel=self.channel,
                dlc=self.dlc,
                data=bytearray(self.data),
                is_fd=self.is_fd,
                is_rx=self.is_rx,
                bitrate_switch=self.bitrate_switch,
                error_state_indicator=self.error_state_indicator,
            )
        m = _new(Message)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = False
        m.is_error_frame = False
        m.channel = self.channel
        m.dlc = self.dlc
        m.data = bytearray(self.data)
        m.is_fd = False
        m.is_rx = self.is_rx
        m.bitrate_switch = False
        m.error_state_indicator = False
        return m


def _new_data_frame(cls: type[Message], timestamp: float, arbitration_id: int, data: bytes) -> Message:
    """An 11-bit classic data frame of class ``cls``, its slots set directly (the fast path)."""
    m = _new(cls)
    m.timestamp = timestamp
    m.arbitration_id = arbitration_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.dlc = len(data)
    m.data = bytearray(data)
    m.is_fd = False
    m.is_rx = False
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


def make_frame(timestamp: float, arbitration_id: int, data: bytes) -> Message:
    """An 11-bit classic CAN data frame carrying ``data``."""
    if not FAST_PATH:  # pragma: no cover
        return Message(
            timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=False, data=data
        )
    return _new_data_frame(SimFrame, timestamp, arbitration_id, data)


class HandedOverFrame(SimFrame):
    """A frame built for one send to one receiver: its deep copy is itself (see above)."""

    __slots__ = ()

    def __deepcopy__(self, memo: Any) -> Message:
        return self


def make_handed_over_frame(timestamp: float, arbitration_id: int, data: bytes) -> Message:
    """A fresh :class:`HandedOverFrame` (only for a virtual channel with one receiver)."""
    return _new_data_frame(HandedOverFrame, timestamp, arbitration_id, data)
