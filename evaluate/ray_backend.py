"""``python -m evaluate --backend ray``: the episodes as Ray tasks over a cluster, streamed back as they finish.

:class:`RayPool` has the one method of a multiprocessing pool the CLI uses,
``imap_unordered``: every episode is one task (one CPU), at most
``max_in_flight`` are submitted at a time, and each result is yielded to
the caller as soon as it is done, so the CLI appends it to the same
append-only CSV as with local workers and an interrupted sweep resumes.
Each node of the cluster must have the project installed, and model files
must be at the same absolute path on every node (a shared file system).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

__all__ = ["RayPool"]


def _run_task(fn: Callable[[Any], Any], item: Any) -> Any:
    try:
        import torch

        torch.set_num_threads(1)  # one core per task: the tasks fill the cluster
    except ImportError:  # pragma: no cover
        pass
    return fn(item)


class RayPool:
    """Episodes as Ray tasks; ``address`` None starts a local instance on loopback."""

    def __init__(self, address: str | None = None, max_in_flight: int | None = None, num_cpus: int | None = None) -> None:
        from eurobot_gym.ray_cluster import connect

        connect(address, num_cpus=num_cpus)
        import ray

        self._ray = ray
        self._task = ray.remote(num_cpus=1, max_retries=2)(_run_task)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.max_in_flight = max_in_flight or max(2, 2 * cpus)

    def __enter__(self) -> "RayPool":
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        ray = self._ray
        pending = iter(items)
        in_flight: list[Any] = []
        fn_ref = ray.put(fn)

        def submit() -> bool:
            try:
                item = next(pending)
            except StopIteration:
                return False
            in_flight.append(self._task.remote(fn_ref, item))
            return True

        while len(in_flight) < self.max_in_flight and submit():
            pass
        while in_flight:
            done, rest = ray.wait(in_flight, num_returns=1)
            in_flight[:] = rest
            submit()
            yield ray.get(done[0])
