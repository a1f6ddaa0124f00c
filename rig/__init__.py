"""The application layer of the Aberdeen rig software: config, sessions, plans, recording, CLI."""

__version__ = "0.1.0"
