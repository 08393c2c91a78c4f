"""Where independent jobs run in parallel: a local process pool, or Ray.

Shared by every stage that fans work out (a study's trials, a calibration's twin runs): a job
is a picklable top-level function applied to picklable items, each in its own worker process.
``ray`` (the ``ray`` extra) runs the same jobs on a local Ray instance bound to localhost, or
joins an existing cluster at ``address``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tdcr.errors import TdcrError

EXECUTORS = ("local", "ray")
"""Where jobs run: a local process pool, or Ray."""


def check_executor(executor: str) -> None:
    """Refuse an executor that is not one of :data:`EXECUTORS`, before anything runs."""
    if executor not in EXECUTORS:
        raise TdcrError(f"executor must be one of {list(EXECUTORS)}. Got {executor!r}")


class WorkerPool:
    """Worker processes kept for several rounds of jobs (process start-up and imports are paid
    once). Open with :func:`worker_pool`."""

    def __init__(self, submit: Callable[[Callable, Any], Any], wait: Callable[[list], Iterator]) -> None:
        self._submit = submit
        self._wait = wait

    def unordered(self, function: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        """``(index, function(item))`` for every item, as each finishes."""
        handles = {self._submit(function, item): index for index, item in enumerate(items)}
        for handle, result in self._wait(list(handles)):
            yield handles[handle], result

    def map(self, function: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        """``[function(item) for item in items]``, computed in parallel, in input order."""
        results: dict[int, Any] = dict(self.unordered(function, items))
        return [results[i] for i in range(len(items))]


@contextlib.contextmanager
def worker_pool(executor: str, workers: int | None, address: str | None = None) -> Iterator[WorkerPool]:
    """A :class:`WorkerPool` of ``workers`` processes (``None``: one per core) on ``executor``."""
    check_executor(executor)
    if executor == "local":
        with ProcessPoolExecutor(max_workers=workers) as pool:

            def finished(futures: list) -> Iterator[tuple[Any, Any]]:
                for future in as_completed(futures):
                    yield future, future.result()

            try:
                yield WorkerPool(pool.submit, finished)
            except BaseException:  # a job failed or we were stopped: drop the queued jobs
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return
    with _ray_session(workers, address) as ray:
        remotes: dict[Callable, Any] = {}

        def submit(function: Callable, item: Any):
            if function not in remotes:
                remotes[function] = ray.remote(num_cpus=1)(function)
            return remotes[function].remote(item)

        def ready(refs: list) -> Iterator[tuple[Any, Any]]:
            waiting = list(refs)
            try:
                while waiting:
                    done, waiting = ray.wait(waiting, num_returns=1)
                    yield done[0], ray.get(done[0])
            finally:  # on a failure, nothing of ours keeps running on a joined cluster
                for ref in waiting:
                    ray.cancel(ref)

        yield WorkerPool(submit, ready)


@contextlib.contextmanager
def _ray_session(workers: int | None, address: str | None) -> Iterator[Any]:
    try:
        import ray
    except ImportError as error:
        raise TdcrError("the Ray executor needs the 'ray' extra: pip install 'tdcr[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:  # a local instance listens on localhost only; --address joins an existing cluster
        # (whose size is its own: Ray refuses num_cpus when joining one)
        local = {} if address else {"_node_ip_address": "127.0.0.1", "num_cpus": workers}
        ray.init(address=address, include_dashboard=False, log_to_driver=False, **local)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()
