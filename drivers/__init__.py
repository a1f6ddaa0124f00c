"""Device adapters for the Aberdeen rig over python-can. Imports nothing of ``rig`` or ``sim``."""
