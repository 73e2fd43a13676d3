"""Connecting to Ray: an existing cluster (``--address auto`` or ``ray://host:10001``) or a local instance.

Shared by ``python -m train --backend rllib`` and ``python -m evaluate --backend ray``.

Ray 2.61 turns token authentication on by default (``RAY_AUTH_MODE=token``):
``ray start --head`` refuses to start without a token, and every node and
driver must present the head's token, taken (first found) from
``RAY_AUTH_TOKEN``, from the file ``RAY_AUTH_TOKEN_PATH`` names, or from
``~/.ray/auth_token``. A connection refused for that is raised here as
:class:`ClusterAuthError`, one line saying what to set; the token itself is
never logged nor put in a message.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

LOG = logging.getLogger("ray_cluster")

__all__ = ["connect", "RayNotInstalled", "ClusterAuthError", "token_source"]

_FIX = ("set RAY_AUTH_MODE=token and RAY_AUTH_TOKEN to the head's token (`ray get-auth-token` on the head prints it), "
        "or copy it to ~/.ray/auth_token (or to a file named by RAY_AUTH_TOKEN_PATH)")


class RayNotInstalled(RuntimeError):
    """Ray is not installed in this environment."""


class ClusterAuthError(RuntimeError):
    """The cluster refused this process for want of its auth token; the message (one line) says what to set."""


def token_source() -> str | None:
    """Where Ray would take this process's auth token from (a description, never the token), or None."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "RAY_AUTH_TOKEN"
    path = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if path:
        return f"RAY_AUTH_TOKEN_PATH={path}"
    default = Path.home() / ".ray" / "auth_token"
    if default.is_file():
        return str(default).replace(str(Path.home()), "~", 1)
    return None


def _auth_mode() -> str:
    """This process's Ray auth mode, as Ray resolves it ("token", the 2.61 default, or "disabled")."""
    try:
        from ray._raylet import AuthenticationMode, get_authentication_mode

        return "token" if get_authentication_mode() == AuthenticationMode.TOKEN else "disabled"
    except Exception:  # an older Ray without token auth, or a private API that moved
        return os.environ.get("RAY_AUTH_MODE", "disabled").strip().lower() or "disabled"


def _auth_failure(err: BaseException) -> BaseException | None:
    """Ray's authentication error in ``err``'s chain, or None when the failure is something else."""
    try:
        from ray.exceptions import AuthenticationError
    except ImportError:  # pragma: no cover - an older Ray
        AuthenticationError = ()  # noqa: N806
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if (AuthenticationError and isinstance(err, AuthenticationError)) or "InvalidAuthToken" in str(err):
            return err
        err = err.__cause__ or err.__context__
    return None


def _auth_message(address: str, err: BaseException) -> str:
    """One line for a refused connection: what is wrong and what to set. Ray's text is read, never echoed."""
    raw = str(getattr(err, "message", err))
    where = f"the Ray cluster at {address}"
    if "RAY_AUTH_TOKEN_PATH" in raw and "cannot be opened" in raw:
        return (f"cannot connect to {where}: RAY_AUTH_TOKEN_PATH={os.environ.get('RAY_AUTH_TOKEN_PATH', '')} "
                f"cannot be read or is empty; {_FIX}")
    if _auth_mode() != "token":
        return (f"{where} wants an auth token, but RAY_AUTH_MODE is 'disabled' in this process: {_FIX}")
    source = token_source()
    if source is None:
        return (f"{where} needs its auth token and this process has none: {_FIX} "
                "(if the cluster was started with RAY_AUTH_MODE=disabled, set that here too)")
    if "authentication disabled" in raw and raw.startswith("RPC error"):
        return (f"{where} has token authentication disabled (started with RAY_AUTH_MODE=disabled) and refused the "
                f"token from {source}: set RAY_AUTH_MODE=disabled here too, or better restart it with a token")
    return (f"{where} rejected this process's auth token (from {source}): {_FIX}; RAY_AUTH_TOKEN comes first, "
            "then RAY_AUTH_TOKEN_PATH, then ~/.ray/auth_token")


def connect(address: str | None = None, num_cpus: int | None = None) -> None:
    """Attach to the cluster at ``address``, or start a local one on loopback (``num_cpus``: default all).

    Does nothing when this process is already connected (a test or a
    notebook that called ``ray.init`` itself). Every node of a cluster must
    have the project installed (``pip install -e '.[scale]'``), since the
    workers import it. A cluster with token authentication (Ray's default)
    needs its token here too (``RAY_AUTH_TOKEN`` or ``~/.ray/auth_token``):
    without it, or with a wrong one, :class:`ClusterAuthError`.
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no phoning home from a closed network
    try:
        import ray
    except ImportError as err:
        raise RayNotInstalled("Ray is not installed: pip install -e '.[scale]'") from err
    if ray.is_initialized():
        return
    if address:
        mode = _auth_mode()
        auth = f"token from {token_source() or 'nowhere'}" if mode == "token" else "auth disabled"
        LOG.info("connecting to the Ray cluster at %s (%s)", address, auth)
        try:
            ray.init(address=address, log_to_driver=True)
        except Exception as err:
            failure = _auth_failure(err)
            if failure is None:
                raise
            LOG.debug("Ray refused the connection: %s", getattr(failure, "message", failure))  # no token in it
            if ray.is_initialized():  # pragma: no cover - a half-made connection (Ray Client)
                ray.shutdown()
            raise ClusterAuthError(_auth_message(address, failure)) from None
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=True)
