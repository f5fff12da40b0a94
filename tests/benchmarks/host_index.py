"""How fast the host is right now: seconds of a fixed single-threaded CPU workload.

This machine's speed moves by up to ~1.8x within a session (other tenants, clock); benchmarks record this
index beside their timings so that two runs can be compared. The workload mixes what a survey does: a
Python loop (interpreter overhead between numpy calls), small batched linear algebra, and cv2.remap,
in two processes at once. ``steal_fraction`` reads the hypervisor's steal time from /proc/stat: on this
VM it was 2-8 % in quiet spells and 30-34 % in slow ones.

    .venv/bin/python tests/benchmarks/host_index.py      # prints the index in seconds (lower is faster)
"""

from __future__ import annotations

import os
import subprocess
import sys

CODE = r"""
import time
import cv2
import numpy as np
cv2.setNumThreads(1)
rng = np.random.default_rng(0)
img = (rng.random((360, 640)) * 255).astype(np.float32)
mx = (rng.random((3000, 121)) * 600).astype(np.float32)
my = (rng.random((3000, 121)) * 330).astype(np.float32)
H = rng.normal(size=(3000, 8, 8)); H = H @ np.swapaxes(H, 1, 2) + 8 * np.eye(8)
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    s = 0
    for i in range(400_000):
        s += i
    for _ in range(20):
        cv2.remap(img, mx, my, cv2.INTER_LINEAR)
        np.linalg.inv(H)
    best = min(best, time.perf_counter() - t)
print(best)
"""


def host_index_s(workers: int = 2) -> float:
    """Best of three of the workload in each of ``workers`` single-threaded processes run at once (the
    slowest's, seconds): with two, a core taken by the hypervisor shows (a survey uses both)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen([sys.executable, "-c", CODE], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(workers)
    ]
    return max(float(p.communicate()[0].strip()) for p in procs)


def cpu_times() -> tuple[float, float]:
    """(steal, total) jiffies of all CPUs since boot (/proc/stat), for ``steal_fraction``; zeros elsewhere."""
    try:
        f = [float(v) for v in open("/proc/stat").readline().split()[1:]]
    except OSError:
        return 0.0, 0.0
    return (f[7] if len(f) > 7 else 0.0), sum(f[:8])


def steal_fraction(before: tuple[float, float], after: tuple[float, float]) -> float | None:
    """Share of the CPU time between two ``cpu_times`` that the hypervisor gave to other guests."""
    d = after[1] - before[1]
    return (after[0] - before[0]) / d if d > 0 else None


if __name__ == "__main__":
    print(f"{host_index_s():.3f}")
