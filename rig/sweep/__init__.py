"""Nonlinear regime maps of the drill-string model over an (omega0, v) grid (``rig sweep``).

One simulation per grid point (``sim.model.simulate.simulate``) from steady drilling plus a
small kick; the transient is discarded and what remains is classified (:mod:`.classify`).
Points go in blocks to any ``concurrent.futures``-style executor (:mod:`.execute`: a local
process pool, a Dask ``LocalCluster`` or a Dask scheduler); every finished block becomes one
Parquet part of the store (:mod:`.store`), so a killed sweep resumes where it stopped.

Modules: :mod:`.grid` (``LO:HI:N`` axes and point numbering), :mod:`.task` (the work of one
block, run on a worker), :mod:`.classify`, :mod:`.store`, :mod:`.execute`, :mod:`.plot`.
"""
