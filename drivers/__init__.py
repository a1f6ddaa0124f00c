"""Device adapters for the Aberdeen rig over python-can. Imports nothing of ``rig`` or ``sim``.

Every driver is a ``can.Listener`` built as ``Driver(bus, db, config)`` (never creating the
bus or the database); :class:`DriverSet` is the one listener that dispatches by frame id.
"""

from drivers.base import DeviceDriver
from drivers.batches import FrameBatch, SampleBatch
from drivers.codec import Codec, CodecError, MessageCodec
from drivers.devices import (
    BottomEncoderDriver,
    DynamometerDriver,
    DynamometerSample,
    EddyProbeDriver,
    EddyProbeSample,
    EncoderDriver,
    EncoderSample,
    LoadCellDriver,
    LoadCellSample,
    LvdtDriver,
    LvdtSample,
    TopEncoderDriver,
)
from drivers.driverset import DRIVER_CLASSES, BusHealth, DriverSet, device_config
from drivers.health import DriverHealth
from drivers.motor import MotorCommand, MotorDriver, MotorStatusSample
from drivers.sample_clock import SampleClock

__all__ = [
    "DRIVER_CLASSES",
    "BottomEncoderDriver",
    "BusHealth",
    "Codec",
    "CodecError",
    "DeviceDriver",
    "DriverHealth",
    "DriverSet",
    "DynamometerDriver",
    "DynamometerSample",
    "EddyProbeDriver",
    "EddyProbeSample",
    "EncoderDriver",
    "EncoderSample",
    "FrameBatch",
    "LoadCellDriver",
    "LoadCellSample",
    "LvdtDriver",
    "LvdtSample",
    "MessageCodec",
    "MotorCommand",
    "MotorDriver",
    "MotorStatusSample",
    "SampleBatch",
    "SampleClock",
    "TopEncoderDriver",
    "device_config",
]
