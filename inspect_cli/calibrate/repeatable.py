"""open3d made repeatable: the same captures give the same calibration, byte for byte.

open3d's RANSAC (plane segmentation, feature-matching registration) draws from per-thread generators and its
reductions (ICP's normal equations) sum in thread order, so a seeded run on several threads still differs
from the next one (about 1e-6 in l2c, millimetres after s2v). On one thread, seeded, it does not.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def open3d_repeatable(seed: int = 0) -> Iterator[None]:
    """Run the block with open3d on one thread and its generator seeded with ``seed``; the thread limit
    in force before is restored afterwards.

    Costs about a third more time on the tiny preset's l2c and l2l (2 cores), the price of the same rig
    from the same captures.
    """
    import open3d as o3d

    ut = o3d.utility
    before = ut.get_max_threads()
    ut.set_max_threads(0)
    unlimited = ut.get_max_threads() == before  # no limit was set (0 restores the automatic default)
    ut.set_max_threads(1)
    ut.random.seed(seed)
    try:
        yield
    finally:
        ut.set_max_threads(0 if unlimited else before)
