import logging
import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("INSPECT_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))


@pytest.fixture(autouse=True)
def _package_logger_as_found():
    """The CLI's root callback gives the package logger its own handler, a level and ``propagate = False``
    (inspect_cli/cli/main.py); left so after an in-process CLI test, it hid later tests' records from
    caplog. Each test starts with the logger as the library leaves it."""
    yield
    lg = logging.getLogger("inspect_cli")
    lg.handlers[:] = []
    lg.setLevel(logging.NOTSET)
    lg.propagate = True


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip("../shared/data is absent")
    return d


@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory) -> Path:
    """The tiny simulated site (smooth-slope, seed 0) with calibration captures, shared by every test that only reads it."""
    from inspect_cli.simulate.run import config_for, simulate

    out = tmp_path_factory.mktemp("shared-site") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 0))
    return out


@pytest.fixture(scope="session")
def tiny_site_no_calibration(tmp_path_factory) -> Path:
    """The same tiny site (smooth-slope, seed 0) without calibration captures (12 stereo frames at 320x180):
    what the prior, tracking and survey tests read (never write into it)."""
    from inspect_cli.simulate.run import config_for, simulate

    out = tmp_path_factory.mktemp("site-no-calibration") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 0, calibration=False))
    return out
