"""Per-station work on an existing Dask distributed cluster instead of this machine's process pool.

A job's stations are independent until the merge, so each is one Dask task (``client.map``); the
merge runs here, on what the workers wrote. The workers read the job folder and write the station
surveys where this process tells them (inside the output's temporary folder): they need the same
filesystem, at the same paths, and the same ``inspect_cli`` installed (docs/merge.md, "On a cluster").
Dask is imported only here, inside the functions: a job without a scheduler never loads it.
"""

from __future__ import annotations

import contextlib
import logging
import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from ..errors import ParameterError

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

CONNECT_TIMEOUT_S = 10.0
"""How long to wait for the scheduler to answer, and for it to have a worker."""


@contextlib.contextmanager
def scheduler_client(address: str, connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A ``distributed.Client`` connected to the scheduler at ``address``, with at least one worker.

    Raises
    ------
    ParameterError
        (parameter ``scheduler``) dask.distributed is not installed, the scheduler does not answer
        within ``connect_timeout_s``, or it has no worker.
    """
    try:
        from distributed import Client
    except ImportError as err:
        raise ParameterError(
            "a scheduler needs Dask distributed, which is not installed: pip install 'inspect-cli[cluster]' "
            "(or dask[distributed]) in this environment and on the workers",
            "scheduler",
        ) from err

    def unreachable(err: BaseException) -> ParameterError:
        return ParameterError(
            f"cannot reach the Dask scheduler at {address} ({type(err).__name__}: {err}); "
            "is it running, and is the address tcp://HOST:PORT?",
            "scheduler",
        )

    try:
        _probe(address, connect_timeout_s)
        client = Client(address, timeout=connect_timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise unreachable(err) from err
    try:
        try:
            client.wait_for_workers(1, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as err:
            raise ParameterError(
                f"the Dask scheduler at {address} has no worker (none joined within {connect_timeout_s:g} s)",
                "scheduler",
            ) from err
        log.info("Dask scheduler %s: %d workers", address, len(client.scheduler_info()["workers"]))
        yield client
    finally:
        client.close()


def _probe(address: str, timeout_s: float) -> None:
    """A plain TCP connection to a ``tcp://`` scheduler first: a refused or unknown address fails here at
    once, where a ``Client`` that failed to connect would still try to close itself when collected (and
    print a traceback of its own)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import backends

    scheme, loc = parse_address(address)
    if scheme not in backends:
        raise ValueError(f"unknown address scheme {scheme!r} (known: {', '.join(sorted(backends))})")
    if scheme != "tcp":
        return
    host, port = parse_host_port(loc)
    with socket.create_connection((host, port), timeout=timeout_s):
        pass


def map_on_cluster(
    client: Any, fn: Callable[[T], R], items: Sequence[T], lost: Callable[[T, BaseException], R]
) -> list[R]:
    """``[fn(item) for item in items]``, each a task on ``client``'s workers, in the order given.

    ``fn`` reports its own failures in its value; an exception here is the cluster's (a worker died,
    the task did not unpickle, the scheduler went away), and ``lost(item, error)`` turns it into the
    value for that item, so that one lost task does not lose the others.
    """
    futures = client.map(fn, list(items), pure=False)
    out = []
    for item, f in zip(items, futures, strict=True):
        try:
            out.append(f.result())
        except Exception as err:  # noqa: BLE001 - whatever the cluster raised, reported per item
            out.append(lost(item, err))
    return out
