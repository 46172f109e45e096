"""Dask distributed, for the commands that can spread their tasks over a cluster (`uvs batch`,
`uvs compare`): connecting to a scheduler, or starting a LocalCluster (``--scheduler local``),
and cancelling every task on Ctrl-C. Dask is optional (the ``cluster`` extra): nothing here is
imported unless ``--scheduler`` is given.

The tasks are functions of uvs_cli, so every worker must have the same uvs installed; the files
they read (logs, configs, targets) must be at the same paths on every machine (a shared
filesystem), or be fsspec URLs.
"""

from __future__ import annotations

from contextlib import ExitStack, contextmanager
from typing import Any, Callable, Iterator

from uvs_cli.version import __version__
from uvs_cli.errors import UvsError, WorkerDied

INSTALL_HINT = "--scheduler needs Dask: pip install 'uvs-cli[cluster]'"
LOCAL = "local"
CONNECT_TIMEOUT_S = 10
ANSWER_TIMEOUT_S = CONNECT_TIMEOUT_S + 5   # for the scheduler's identity, once connected
# a scheduler with no worker yet (an autoscaler starting them) is waited for this long, then
# refused: the tasks would otherwise wait for workers forever, with nothing said
WORKER_WAIT_S = 60


def require_dask() -> Any:
    """The distributed module, or UvsError with the one line saying what to install."""
    try:
        import distributed
    except ImportError:
        raise UvsError(INSTALL_HINT) from None
    return distributed


def check_address(address: str) -> None:
    """Bad usage before anything runs: an address Dask cannot use (tcp://host:port, tls://...,
    or local)."""
    if address == LOCAL:
        return
    if "://" not in address:
        raise UvsError(f"--scheduler {address}: give the scheduler's address as tcp://HOST:PORT "
                       f"(or 'local' for a cluster on this machine)")
    scheme = address.split("://", 1)[0]
    try:
        from distributed.comm.registry import backends
    except ImportError:     # no Dask: require_dask says what to install
        return
    if scheme not in backends:
        raise UvsError(f"--scheduler {address}: Dask has no {scheme}:// connections (it has "
                       f"{', '.join(s + '://' for s in sorted(backends))}): give the scheduler's address "
                       f"as tcp://HOST:PORT")


def _worker_version() -> str:
    import uvs_cli

    return uvs_cli.__version__


@contextmanager
def dask_client(address: str, local_workers: int | None = None,
                allowed_failures: int | None = None) -> Iterator[Any]:
    """A Client of the scheduler at ``address``, or of a LocalCluster of ``local_workers``
    single-threaded worker processes when ``address`` is 'local'. ``allowed_failures``: how many
    times the LocalCluster's scheduler reschedules a task whose worker died (a remote scheduler
    keeps its own setting, distributed.scheduler.allowed-failures). Closed on the way out."""
    distributed = require_dask()
    check_address(address)
    import dask

    cluster = None
    settings = {"distributed.scheduler.allowed-failures": allowed_failures} if allowed_failures is not None else {}
    with dask.config.set(settings):
        try:
            if address == LOCAL:
                cluster = distributed.LocalCluster(n_workers=local_workers or 1, threads_per_worker=1,
                                                   processes=True, dashboard_address=None)
                client = distributed.Client(cluster)
            else:
                _probe(address)
                client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:  # includes asyncio's TimeoutError: nothing listens there
            raise UvsError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    with ExitStack() as stack:      # on the way out: the client closed, the cluster, Dask's logs restored
        stack.callback(_quiet_dask())
        if cluster is not None:
            stack.callback(cluster.close)
        stack.callback(client.close)
        if address != LOCAL:
            _wait_for_a_worker(client, address)
        _check_workers(client, address)
        yield client


def _quiet_dask() -> Callable[[], None]:
    """Dask's own log lines (its client's tracebacks when the scheduler goes away, mid-run or at
    the end) kept off stderr while uvs runs the tasks: uvs says what happened in one line.
    Returns what restores them."""
    import logging

    loggers = [logging.getLogger(n) for n in ("distributed", "distributed.client", "distributed.core")]
    before = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)

    def restore() -> None:
        for lg, level in zip(loggers, before):
            lg.setLevel(level)
    return restore


def _probe(address: str) -> None:
    """UvsError unless a Dask scheduler answers at ``address`` (ANSWER_TIMEOUT_S). Dask's
    own Client waits forever on a port where something else listens (the dashboard's HTTP, a
    worker's port): its connect succeeds, and the handshake that follows is never answered."""
    import asyncio

    from distributed.core import rpc
    from distributed.security import Security

    async def identity() -> dict:
        r = rpc(address, connection_args=Security().get_connection_args("client"), timeout=CONNECT_TIMEOUT_S)
        try:
            # longer than the connect timeout, so that nothing listening is said as such (the
            # connect's OSError) and only a server that accepts and never answers runs into it
            return await asyncio.wait_for(r.identity(), ANSWER_TIMEOUT_S)
        finally:
            await r.close_rpc()

    try:
        asyncio.get_running_loop()
    except RuntimeError:
        pass
    else:       # called from a running event loop (a notebook): Dask's client is left to connect
        return
    try:
        ident = asyncio.run(identity())
    except asyncio.TimeoutError:
        raise UvsError(f"--scheduler {address}: something listens there but no Dask scheduler answers "
                       f"within {ANSWER_TIMEOUT_S} s (the dashboard's port? a scheduler listens on 8786 "
                       f"unless told otherwise)") from None
    except OSError as exc:
        raise UvsError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    kind = ident.get("type") if isinstance(ident, dict) else None
    if kind != "Scheduler":
        raise UvsError(f"--scheduler {address}: that is a Dask {kind or 'server'}, not a scheduler: give "
                       f"the scheduler's address")


def _wait_for_a_worker(client: Any, address: str) -> None:
    """UvsError when no worker joins the scheduler within WORKER_WAIT_S (said at once when
    there is none yet: the batch waits)."""
    if client.scheduler_info().get("workers"):
        return
    import sys

    print(f"uvs: the scheduler at {address} has no worker yet: waiting up to {WORKER_WAIT_S} s for one "
          f"(start them with: dask worker {address})", file=sys.stderr, flush=True)
    import asyncio

    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except (TimeoutError, asyncio.TimeoutError):
        raise UvsError(f"--scheduler {address}: no worker joined the scheduler in {WORKER_WAIT_S} s: "
                       f"start them with: dask worker {address}") from None


def _check_workers(client: Any, address: str) -> None:
    """Every worker present must run this uvs: a worker without it fails every task."""
    try:
        versions = client.run(_worker_version)
    except Exception as exc:  # noqa: BLE001 - ModuleNotFoundError raised on a worker
        raise UvsError(f"--scheduler {address}: a worker cannot run uvs ({type(exc).__name__}: "
                       f"{exc}); install uvs-cli {__version__} on every worker") from None
    other = sorted({v for v in versions.values() if v != __version__})
    if other:
        raise UvsError(f"--scheduler {address}: workers run uvs {', '.join(other)}, this is "
                       f"{__version__}: install the same version everywhere")


class ClusterLost(WorkerDied):
    """The Dask scheduler went away while the tasks ran (exit 3, as a worker killed): the ones
    not done did not run."""

    def __init__(self, message: str) -> None:
        RuntimeError.__init__(self, message)


def lost(client: Any, exc: BaseException | None) -> bool:
    """Whether a task ended because the client lost its scheduler (its tasks cancelled), not by
    anything of its own."""
    from concurrent.futures import CancelledError

    return isinstance(exc, CancelledError) or getattr(client, "status", "running") not in ("running", "newly-created")


def cancel(client: Any, futures: list) -> None:
    """Ctrl-C: the cluster's tasks of this run are cancelled, not left running for nobody."""
    try:
        client.cancel(list(futures), force=True)
    except Exception:  # noqa: BLE001 - the connection may be gone already; nothing else to do
        pass
