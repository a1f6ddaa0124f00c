"""The application layer of the Aberdeen rig software: config, sessions, plans, recording, CLI."""

from rig._mf4 import defer_mf4 as _defer_mf4

__version__ = "0.1.0"

_defer_mf4()  # python-can's MF4 module loads asammdf when first used (rig/_mf4.py)
