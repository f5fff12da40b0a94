"""The simulator: synthetic excavation sites with ground truth (docs/simulate.md).

Modules: ``config`` (SimConfig, presets), ``rigs`` (true and nominal rig), ``scenes`` (terrain),
``sensors`` (ray-cast camera and LiDAR), ``captures`` (calibration captures), ``poses`` (truth pose
rows) and ``run`` (``simulate``: the site folder).
"""
