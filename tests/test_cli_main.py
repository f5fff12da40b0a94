"""The `inspect` entry point itself (main: run the app, flush, leave without the interpreter's teardown)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def _inspect(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "inspect_cli.cli.main", *args], capture_output=True, text=True, timeout=120
    )


def test_main_exit_codes_and_flushed_output(tmp_path):
    ok = _inspect("--version")
    assert ok.returncode == 0 and ok.stdout.startswith("inspect ")
    usage = _inspect("no-such-command")
    assert usage.returncode == 2 and "No such command" in usage.stderr
    missing = _inspect(
        "survey",
        str(tmp_path / "nowhere"),
        "--rig",
        str(tmp_path / "rig.yaml"),
        "--prior",
        "p.tif",
        "-o",
        "out",
    )
    assert missing.returncode == 1 and "nowhere" in missing.stderr and "Traceback" not in missing.stderr


def test_main_output_survives_the_fast_exit():
    """A command's whole JSON reaches the pipe before the process leaves."""
    rig = Path(__file__).resolve().parents[1] / "calib" / "nominal-rig.yaml"
    r = _inspect("calibrate", "diff", str(rig), str(rig), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["transforms"] and all(t["rotation_deg"] == 0 for t in d["transforms"])


@pytest.mark.slow
def test_ctrl_c_prints_one_line_exits_130_and_writes_nothing(tmp_path):
    """SIGINT while `inspect simulate` writes into its temporary folder. The tiny preset (the default) is
    interrupted at the same point as the standard one (the temporary folder's first appearance: the start of
    write_site) and then still has seconds of rendering to do (about 4 s, measured under load, against the
    0.1 s poll); the standard preset only spent ~50 s more in make_world (its 2 cm terrain and 3 mm
    texture) before that folder existed."""
    import signal
    import time

    out = tmp_path / "site"
    p = subprocess.Popen(
        [sys.executable, "-m", "inspect_cli.cli.main", "simulate", str(out), "--preset", "tiny"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Interrupt once the work has begun: the simulator's temporary folder beside OUT exists.
        for _ in range(3000):  # up to 5 min on a loaded machine; seconds on an idle one
            if list(tmp_path.glob(".site.*")) or p.poll() is not None:
                break
            time.sleep(0.1)
        assert list(tmp_path.glob(".site.*")), "the simulation never started"
        assert p.poll() is None, "the simulation ended before it could be interrupted"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "interrupted; nothing written"
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".site.*"))


def test_repeated_warnings_become_one_line_with_the_count():
    import logging

    from inspect_cli.cli.main import _Repeats

    f = _Repeats()
    recs = [
        logging.LogRecord("inspect_cli.x", logging.WARNING, "", 0, "planes do not constrain %s", (i,), None)
        for i in range(6)
    ]
    assert [f.filter(r) for r in recs] == [True] + [False] * 5
    other = logging.LogRecord("inspect_cli.x", logging.WARNING, "", 0, "another", (), None)
    assert f.filter(other)
    got = []
    h = logging.Handler()
    h.emit = got.append
    lg = logging.getLogger("inspect_cli")
    lg.addHandler(h)
    try:
        f.report()
    finally:
        lg.removeHandler(h)
    assert [r.getMessage() for r in got] == ["5 more like: planes do not constrain 0"]
