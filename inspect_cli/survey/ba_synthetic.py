"""Moved to tests/ba_synthetic.py (a test fixture, it needs the simulator). This re-export keeps
tests/test_survey.py's ``from inspect_cli.survey.ba_synthetic import make_problem`` working until it
imports ``from ba_synthetic import make_problem``; it resolves only where tests/ is on ``sys.path`` (pytest)."""

from ba_synthetic import SyntheticBA, make_problem, terrain_z  # noqa: F401
