"""The sweep's tracking split into runs of keyframes tracked at once, and merged back into one chain.

A sweep's on-line pose chain is sequential, each frame's pose waiting for the last; cut into
``config.threads`` contiguous runs of keyframes, each with its own chain, the runs are tracked at
once: all but the first in forked processes (``forked``: the children inherit the images without a
copy, and do not share the GIL), or in threads. ``merge_tracks`` puts the later chains onto the
earlier ones where they overlap.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
import warnings
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import partial
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from ..errors import InspectError
from ..geometry import invert, mean_rotation
from .tracker import TrackingInputs, TrackingPass, Tracks, track_sweep
from .types import Observations

log = logging.getLogger(__name__)


def track_sweep_parts(inputs: TrackingInputs, job: TrackingPass) -> Tracks:
    """``track_sweep`` with the keyframes cut into ``config.threads`` contiguous runs, tracked at once.

    Each run tracks its own keyframes over the frames they reach, with its own on-line pose chain:
    a sweep's tracking is otherwise one sequential chain, each frame's pose waiting for the last.
    Where two runs meet, the frames between the first keyframe of the later run and the last target
    of the earlier one are tracked by both (features of both runs, as the single chain would have
    them), and the later chain is moved rigidly onto the earlier one there (its start has only the
    joint readings' pose). Merged, the tracks are the single chain's, with point ids renumbered.
    A run needs at least 4 keyframes; the runs after the first go to forked processes where
    ``config.processes`` and the platform allow (``can_fork``), else to threads.
    """
    config = inputs.config
    parts = max(1, min(int(config.threads), len(job.keyframes) // 4))
    if parts == 1:
        return track_sweep(inputs, job)
    runs = split_runs(job, parts)
    one = partial(track_sweep, replace(inputs, config=replace(config, threads=1)))
    if config.processes and can_fork():
        # Threads share one GIL, and the KLT's bookkeeping between numpy calls holds it: two runs in
        # threads reached ~1.2x on 2 cores, in processes ~1.8x (their CPU seconds over the wall time).
        later = [forked(partial(one, run)) for run in runs[1:]]
        try:
            first = one(runs[0])
            out = [first] + [wait() for wait in later]
        finally:
            for wait in later:
                wait.cancel()
    else:
        with ThreadPoolExecutor(max_workers=parts) as pool:
            out = list(pool.map(one, runs))
    return merge_tracks([(tr, run.frames) for tr, run in zip(out, runs, strict=True)], job.T_init, job.online)


def split_runs(job: TrackingPass, parts: int) -> list[TrackingPass]:
    """``job`` as ``parts`` passes over contiguous runs of its keyframes, each over the frames its
    keyframes reach (themselves and their targets); only the first keeps the progress bar (rich shows
    one live display at a time)."""
    kept, refs, targets = job.frames, np.asarray(job.keyframes), job.targets
    pos = {int(k): i for i, k in enumerate(kept)}
    # The first run (in this process, which also waits for the others and merges) gets the smaller
    # share of an odd count: on the standard sweep 6 + 5 keyframes took 0.89 / 0.65 s, 5 + 6 0.66 / 0.71 s.
    sizes = sorted(len(r) for r in np.array_split(refs, parts))
    out = []
    for i, rr in enumerate(np.split(refs, np.cumsum(sizes)[:-1])):
        reach = [pos[int(r)] for r in rr] + [pos[t] for r in rr for t in targets.get(int(r), []) if t in pos]
        ks = kept[min(reach) : max(reach) + 1]
        out.append(replace(job, frames=ks, keyframes=rr, desc=job.desc if i == 0 else None))
    return out


def merge_tracks(parts: list[tuple[Tracks, np.ndarray]], T_init: np.ndarray, online: bool) -> Tracks:
    """One ``Tracks`` from those of consecutive runs of keyframes (``track_sweep_parts``)."""
    T = T_init.copy()
    done = np.zeros(len(T_init), bool)
    obs: list[Observations] = []
    offsets: list[int] = []
    prior, ref_frame = [], []
    off = 0
    succ = np.full((len(parts), len(T_init)), np.nan)
    for i, (tr, ks) in enumerate(parts):
        Tp = tr.T_track
        shared = ks[done[ks]]
        pts = tr.points_prior
        if online and shared.size:
            # the later chain onto the earlier one, on the frames both tracked (mean rigid motion);
            # its prior points (cast with its chain's poses) move with it
            D = T[shared] @ invert(Tp[shared])
            M = np.eye(4)
            M[:3, :3] = mean_rotation(D[:, :3, :3])
            M[:3, 3] = D[:, :3, 3].mean(axis=0)
            Tp = M @ Tp
            pts = pts @ M[:3, :3].T + M[:3, 3]
        elif online and i:
            log.warning(
                "tracking run %d shares no frame with the runs before it: its poses keep the readings' placement",
                i,
            )
        new = ks[~done[ks]]
        T[new] = Tp[new]
        done[ks] = True
        obs.append(tr.obs)
        offsets.append(off)
        prior.append(pts)
        ref_frame.append(tr.ref_frame)
        off += len(tr.points_prior)
        succ[i] = tr.frame_success
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: frames no run tracked into
        frame_success = np.nanmean(succ, axis=0)
    return Tracks(
        Observations.concat(obs, offsets),
        np.concatenate(prior),
        np.concatenate(ref_frame),
        T,
        sum(tr.attempts for tr, _ in parts),
        frame_success,
    )


def can_fork() -> bool:
    """Whether the later runs can go to forked processes: the platform forks, and this process may
    have children (a daemonic multiprocessing worker may not; it runs them in threads)."""
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


STALL_S = 60.0
"""A forked child alive this long with next to no CPU time is taken as deadlocked (below)."""
STALL_CPU_FRACTION = 0.02
"""... where next to none is under this share of one core over ``STALL_S``. Not zero: a thread stuck on a
lock inherited at the fork while it holds the GIL leaves the main thread waking every 5 ms to ask for the
GIL (seen: 0.75 % of a core, in an OpenCV mutex), while a working child gets tens of percent even on a
machine loaded five-fold."""


@dataclass
class ForkedChild:
    """A forked child computing one value (``forked``)."""

    process: mp.process.BaseProcess
    """The child."""
    conn: Connection
    """The pipe's receiving end."""
    fn: Callable[[], object] | None = None
    """What the child computes: run here instead when the child is stuck."""
    stall_s: float = STALL_S
    """Wall seconds without CPU time after which the child is taken as stuck."""

    def __call__(self):
        """Wait for the child and return its value (or raise its exception).

        A child forked from a process with other threads can inherit a lock held by one of them (a
        library's thread pool) and wait on it for ever, at no CPU: seen twice under heavy load. A
        child that has used no CPU time for ``stall_s`` is stopped and its work done here instead.
        """
        try:
            # (wall, cpu) samples of the child; stuck when the last stall_s of them hold almost no CPU.
            seen = deque([(time.monotonic(), _cpu_seconds(self.process.pid))])
            while not self.conn.poll(min(5.0, self.stall_s / 4)):
                now, cpu = time.monotonic(), _cpu_seconds(self.process.pid)
                if cpu is None or seen[0][1] is None or not self.process.is_alive():
                    seen = deque([(now, cpu)])
                    if not self.process.is_alive():
                        break
                    continue
                seen.append((now, cpu))
                while len(seen) > 2 and now - seen[1][0] >= self.stall_s:
                    seen.popleft()  # keep a window just over stall_s long
                t0, c0 = seen[0]
                if (
                    self.fn is not None
                    and now - t0 >= self.stall_s
                    and cpu - c0 < STALL_CPU_FRACTION * (now - t0)
                ):
                    log.warning(
                        "a survey worker process (pid %d) used %.2f s of CPU in %.0f s (a lock inherited at the "
                        "fork): stopped, its part of the sweep is tracked here",
                        self.process.pid,
                        cpu - c0,
                        now - t0,
                    )
                    self.cancel()
                    return self.fn()
            kind, value = self.conn.recv()
        except EOFError:
            self.process.join()
            raise InspectError(
                f"a survey worker process died (exit code {self.process.exitcode}); "
                "rerun, or pass `threads=1` to run in one process"
            ) from None
        finally:
            self.conn.close()
        self.process.join()
        if kind == "err":
            raise value
        return value

    def cancel(self) -> None:
        """Stop the child if it is still running (its value is not wanted)."""
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()


def _cpu_seconds(pid: int | None) -> float | None:
    """User + system CPU seconds of process ``pid`` (Linux /proc); None where unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def forked(fn: Callable[[], object], stall_s: float = STALL_S) -> ForkedChild:
    """Run ``fn()`` in a forked child process, which inherits every array it needs without a copy.

    Its value (or exception) comes back pickled through a pipe; call the returned ``ForkedChild`` to
    wait for it."""
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    with warnings.catch_warnings():
        # Python 3.12+ warns about fork in a threaded process; nothing here holds a lock across it
        # (the decoding pool is shut down and the prefetching import has been joined).
        warnings.simplefilter("ignore", DeprecationWarning)
        proc = ctx.Process(target=_child, args=(fn, recv, send), daemon=True, name="survey run")
        proc.start()
    send.close()
    return ForkedChild(proc, recv, fn, stall_s)


def _child(fn: Callable[[], object], recv: Connection, send: Connection) -> None:
    """The forked process: ``fn()``'s value or exception into ``send``."""
    recv.close()
    try:
        out = ("ok", fn())
    except BaseException as e:  # noqa: BLE001  (handed to the parent, which raises it)
        out = ("err", e)
    try:
        send.send(out)
    except Exception as e:  # noqa: BLE001  (an exception that does not pickle)
        send.send(("err", InspectError(f"survey worker: {type(out[1]).__name__}: {out[1]} ({e})")))
    send.close()
