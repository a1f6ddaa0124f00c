"""The drill-string models, their numerics and stability, and the simulated rig node.

Imports nothing of ``rig`` or ``drivers``.
"""
