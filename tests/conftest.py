import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("INSPECT_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip("../shared/data is absent")
    return d


@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory) -> Path:
    """One tiny simulated site (smooth-slope, seed 0) shared by every test that only reads it."""
    from inspect_cli.simulate.run import config_for, simulate

    out = tmp_path_factory.mktemp("shared-site") / "site"
    simulate(out, config_for("smooth-slope", "tiny", 0))
    return out
