"""Tasks on this machine's cores by default, on a Dask distributed cluster on request (issue 20).

:func:`map_tasks` runs ``fn(item, **shared)`` for every item and returns the results in item
order. Without a scheduler address the tasks run on a thread pool of this machine's cores
(the numerical kernels release the GIL; Dask's local threaded scheduler would be the same
pool behind a 0.4 s import, and Dask is the optional ``distributed`` extra). With an
address (``--scheduler tcp://host:8786`` or ``DASK_SCHEDULER_ADDRESS``) they run on that
``distributed`` cluster: the `shared` objects are scattered to the workers once, the items
are mapped, the results gathered.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from typing import Any

from toolkit.errors import InputError

log = logging.getLogger(__name__)

ENV_SCHEDULER = "DASK_SCHEDULER_ADDRESS"


def scheduler_address(scheduler: str | None = None) -> str | None:
    """The scheduler to use: `scheduler`, else ``$DASK_SCHEDULER_ADDRESS``, else None (local)."""
    addr = scheduler if scheduler else os.environ.get(ENV_SCHEDULER) or None
    return addr.strip() if addr else None


def local_workers() -> int:
    """Threads of the local scheduler: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def map_tasks(
    fn: Callable[..., Any],
    items: Sequence[Any],
    *,
    shared: dict[str, Any] | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[Any]:
    """``[fn(item, **shared) for item in items]``, run as one task per item (see module doc)."""
    shared = dict(shared or {})
    items = list(items)
    addr = scheduler_address(scheduler)
    if addr is not None:
        return _distributed(fn, items, shared, addr)
    n = workers or local_workers()
    if len(items) <= 1 or n == 1:
        return [fn(it, **shared) for it in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(n) as ex:
        return list(ex.map(lambda it: fn(it, **shared), items))


def map_threads(fn: Callable[[Any], Any], items: Sequence[Any], workers: int | None = None) -> list[Any]:
    """``[fn(item) for item in items]`` on threads of this process, never on a cluster: for a
    kernel's own parallel parts (NumPy and k-d tree work that releases the GIL) whose results
    live in this process's memory, whatever ``$DASK_SCHEDULER_ADDRESS`` says."""
    items = list(items)
    n = min(workers or local_workers(), len(items))
    if n <= 1:
        return [fn(it) for it in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(n) as ex:
        return list(ex.map(fn, items))


def _distributed(fn, items, shared, address):
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'mirrorlidar[distributed]'") from None
    try:
        client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    with client:
        log.info("running %d tasks on the Dask cluster at %s (%d workers)", len(items), address,
                 len(client.scheduler_info().get("workers", {})))
        futs = {k: client.scatter([v], broadcast=True)[0] for k, v in shared.items()}  # a list: one object
        futures = client.map(fn, items, pure=False, **futs)
        return client.gather(futures)
