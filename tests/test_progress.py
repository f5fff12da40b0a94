"""Progress bars: on a terminal only, so logs written to a file or a pipe get no bars and no blank lines."""

from __future__ import annotations

import io

from rich.console import Console

from inspect_cli import progress


def test_bars_silent_when_stderr_is_not_a_terminal(capsys, monkeypatch):
    monkeypatch.setattr(progress, "stderr", Console(file=io.StringIO(), force_terminal=False))
    monkeypatch.setattr(progress, "_enabled", True)
    assert list(progress.track(range(3), "l2l: registering")) == [0, 1, 2]
    with progress.stage("s2v: the boom axis from the sweep's steps"):
        pass
    assert progress.stderr.file.getvalue() == ""
    assert capsys.readouterr().err == ""


def test_stage_shows_on_a_terminal(monkeypatch):
    monkeypatch.setattr(progress, "stderr", Console(file=io.StringIO(), force_terminal=True, width=100))
    monkeypatch.setattr(progress, "_enabled", True)
    with progress.stage("s2v: the report"):
        pass
    assert "s2v: the report" in progress.stderr.file.getvalue()
    monkeypatch.setattr(progress, "_enabled", False)  # -q: nothing even on a terminal
    progress.stderr.file.truncate(0)
    with progress.stage("s2v: the report"):
        pass
    assert progress.stderr.file.getvalue() == ""
