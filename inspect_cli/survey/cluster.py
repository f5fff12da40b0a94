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

HANDSHAKE_TIMEOUT_S = 5.0
"""How long an open port may take to answer as Dask does (a scheduler sends its handshake on accepting,
in milliseconds); what stays silent longer is not a scheduler. Capped by the connect timeout."""


class NotAScheduler(OSError):
    """The address accepts TCP connections but does not answer with Dask's handshake."""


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
    except NotAScheduler as err:
        raise ParameterError(f"no Dask scheduler at {address}: {err}", "scheduler") from err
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
    """A plain TCP connection to a ``tcp://`` scheduler first, then Dask's handshake, bounded in time.

    A refused or unknown address fails here at once, where a ``Client`` that failed to connect would
    still try to close itself when collected (and print a traceback of its own). An open port that is
    not Dask's (a web server, a plain listener) fails in ``HANDSHAKE_TIMEOUT_S``: distributed's own
    connect waits for the handshake without a bound, and a ``Client`` with it.

    Raises
    ------
    NotAScheduler
        The port is open but did not complete Dask's handshake in time.
    OSError, ValueError
        The address is refused, unknown or malformed.
    """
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
    _handshake(address, min(timeout_s, HANDSHAKE_TIMEOUT_S))


def _run_coroutine(make) -> None:
    """``asyncio.run(make())``, also from a thread whose own event loop is running (a notebook's, a caller's
    async code), where ``asyncio.run`` refuses: there the coroutine gets a loop of its own in a worker thread."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    try:
        asyncio.get_running_loop()
    except RuntimeError:
        asyncio.run(make())
        return
    with ThreadPoolExecutor(1) as pool:
        pool.submit(lambda: asyncio.run(make())).result()


def _handshake(address: str, timeout_s: float) -> None:
    """Dask's comm handshake with ``address`` (``distributed.comm.connect``), given up after ``timeout_s``."""
    import asyncio

    from distributed.comm import connect

    async def shake() -> None:
        comm = await connect(address, timeout=timeout_s)
        await comm.close()

    async def bounded() -> None:
        task = asyncio.ensure_future(shake())
        done, _ = await asyncio.wait({task}, timeout=timeout_s)
        if not done:
            task.cancel()
            # The cancelled read closes its stream; a task left pending would be reported when collected.
            await asyncio.gather(task, return_exceptions=True)
            raise NotAScheduler(f"it accepts connections but sent no Dask handshake within {timeout_s:g} s")
        task.result()

    try:
        _run_coroutine(bounded)
    except NotAScheduler:
        raise
    except Exception as err:  # noqa: BLE001 - whatever Dask's parser made of a foreign answer
        # A closed connection (CommClosedError), or bytes read as Dask's frames: an SSH banner's
        # "length" is exabytes (MemoryError). The address was parsed above: this is the other end.
        raise NotAScheduler(
            f"it answered something that is not Dask's handshake ({type(err).__name__})"
        ) from err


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
