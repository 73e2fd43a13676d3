"""Connecting to Ray: an existing cluster (``--address auto`` or ``ray://host:10001``) or a local instance.

Shared by ``python -m train --backend rllib`` and ``python -m evaluate --backend ray``.
"""

from __future__ import annotations

import logging
import os

LOG = logging.getLogger("ray_cluster")

__all__ = ["connect", "RayNotInstalled"]


class RayNotInstalled(RuntimeError):
    """Ray is not installed in this environment."""


def connect(address: str | None = None, num_cpus: int | None = None) -> None:
    """Attach to the cluster at ``address``, or start a local one on loopback (``num_cpus``: default all).

    Does nothing when this process is already connected (a test or a
    notebook that called ``ray.init`` itself). Every node of a cluster must
    have the project installed (``pip install -e '.[scale]'``), since the
    workers import it.
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no phoning home from a closed network
    try:
        import ray
    except ImportError as err:
        raise RayNotInstalled("Ray is not installed: pip install -e '.[scale]'") from err
    if ray.is_initialized():
        return
    if address:
        LOG.info("connecting to the Ray cluster at %s", address)
        ray.init(address=address, log_to_driver=True)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=True)
