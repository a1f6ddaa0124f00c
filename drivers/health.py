"""The health counters of one device driver (:class:`DriverHealth`).

Every frame a driver receives lands in exactly one *category* (``frames``, ``heartbeats``,
``commands_seen``, ``wrong_length``, ``decode_errors``, ``unknown``, ``error_frames``,
``remote_frames``), so ``received`` is their sum and a fuzz test can account for every frame;
``lost``, ``duplicates``, ``out_of_range``, ``saturated``, ``status_not_ok`` are *properties*
of decoded data frames, counted beside.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar


@dataclass(slots=True)
class DriverHealth:
    """Counters of one driver. Categories (one per received frame) first, then properties."""

    frames: int = 0  # data frames decoded
    heartbeats: int = 0  # node heartbeat frames
    commands_seen: int = 0  # frames with the id of a command this driver sends (another host)
    wrong_length: int = 0
    decode_errors: int = 0
    unknown: int = 0  # ids (or extended ids) not belonging to this driver
    error_frames: int = 0
    remote_frames: int = 0
    # properties of decoded data frames
    lost: int = 0  # frames missing, from counter gaps
    duplicates: int = 0  # repeated or out-of-order counters (not published)
    out_of_range: int = 0
    saturated: int = 0
    status_not_ok: int = 0
    # other
    stale: bool = True  # as of the last is_stale() call (True before any frame)
    stale_events: int = 0  # transitions fresh -> stale seen by is_stale()
    listener_errors: int = 0  # exceptions reported through on_error
    subscriber_errors: int = 0  # exceptions raised by subscribe() callbacks
    send_retries: int = 0
    send_errors: int = 0

    CATEGORIES: ClassVar[tuple[str, ...]] = (
        "frames", "heartbeats", "commands_seen", "wrong_length", "decode_errors", "unknown",
        "error_frames", "remote_frames",
    )

    @property
    def received(self) -> int:
        """Every frame this driver was handed (the sum of the categories)."""
        return (self.frames + self.heartbeats + self.commands_seen + self.wrong_length
                + self.decode_errors + self.unknown + self.error_frames + self.remote_frames)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["received"] = self.received
        return out
