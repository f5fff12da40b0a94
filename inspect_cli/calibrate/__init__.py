"""Calibration of the rig from one checkerboard (paper section IV-C): C2C, L2C, L2L and S2V.

Each step is a module with a ``run(...)`` returning a frozen result and writing rig.yaml plus a report
(JSON and PNG plots). :mod:`.api` holds the path-based entry points the CLI calls.
"""
