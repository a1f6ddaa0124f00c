"""Sessions: bus specs and opening buses, the session that wires bus, drivers and (simulated)
rig together, and the clocks (wall or accelerated) that the run engine sleeps on."""
