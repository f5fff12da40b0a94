"""The line under each benchmark section's title: which code, when, and how fast the host was.

    commit 558a22a, 2026-12-20 15:31 UTC, host index 0.324 s (2 cores, 23.4 GB, load 1.20 / 0.95 / 0.80)

``commit`` is ``git rev-parse --short HEAD`` of the checkout the script runs from, with ``+changes`` when
tracked files differ from it (the figures then come from code no commit holds). The host index is
tests/benchmarks/host_index.py's (seconds of a fixed workload; lower is faster).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from host_index import host_index_s

ROOT = Path(__file__).resolve().parents[2]


def commit() -> str:
    """Short hash of HEAD, ``+changes`` when tracked files differ from it; ``unknown`` outside git."""
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    sha = r.stdout.strip()
    if r.returncode != 0 or not sha:
        return "unknown"
    d = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    )
    return sha + ("+changes" if d.stdout.strip() else "")


def now() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def memory_gb() -> float | None:
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return None


def header(index_s: float | None = None) -> str:
    """The stamp line (markdown, italic); measures the host index unless ``index_s`` is given."""
    index_s = host_index_s() if index_s is None else index_s
    load = os.getloadavg()
    mem = memory_gb()
    host = f"{os.cpu_count()} cores" + (f", {mem:.1f} GB" if mem else "")
    return (
        f"_commit {commit()}, {now()}, host index {index_s:.3f} s ({host}, load "
        f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f})_"
    )


def load_note(head: str) -> list[str]:
    """The load a stamp line recorded, said in words: above the cores, single-run timings are noisy."""
    import re

    m = re.search(r"\((\d+) cores.*load ([\d.]+) /", head)
    if not m:
        return []
    cores, load = int(m.group(1)), float(m.group(2))
    if load <= cores:
        return [f"The load was {load:.1f} on {cores} cores when the run started (the stamp)."]
    return [
        f"The load was {load:.1f} on {cores} cores when the run started (the stamp): other work shared the cores "
        "and these single-run timings are noisy."
    ]


def stamped(title: str, head: str) -> list[str]:
    """A section's first lines: its title, a blank line, the stamp ``head`` (``header()`` taken when the
    measurement started), a blank line."""
    return [title, "", head, ""]


if __name__ == "__main__":
    print(header())
