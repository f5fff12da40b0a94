"""The simulator: synthetic excavation sites with ground truth (docs/simulate.md).

Modules: ``config`` (SimConfig, presets, GeorefConfig), ``rigs`` (true and nominal rig, the GNSS
antenna mount), ``scenes`` (terrain), ``sensors`` (ray-cast camera and LiDAR), ``captures``
(calibration captures), ``poses`` (truth pose rows), ``site_coords`` (a site in a CRS: placement and
outputs in site coordinates), ``gnss`` (the cabin's RTK receiver), ``site_folder`` (one site folder from the shared ``World``),
``run`` (``simulate``: one site) and ``stations`` (``simulate_job``: a job of stations along one cut).
"""
