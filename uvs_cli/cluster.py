"""Dask distributed, for the commands that can spread their tasks over a cluster (`uvs batch`,
`uvs compare`): connecting to a scheduler, or starting a LocalCluster (``--scheduler local``),
and cancelling every task on Ctrl-C. Dask is optional (the ``cluster`` extra): nothing here is
imported unless ``--scheduler`` is given.

The tasks are functions of uvs_cli, so every worker must have the same uvs installed; the files
they read (logs, configs, targets) must be at the same paths on every machine (a shared
filesystem), or be fsspec URLs.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator

from uvs_cli.version import __version__
from uvs_cli.errors import UvsError

INSTALL_HINT = "--scheduler needs Dask: pip install 'uvs-cli[cluster]'"
LOCAL = "local"
CONNECT_TIMEOUT_S = 10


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
                client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:  # includes asyncio's TimeoutError: nothing listens there
            raise UvsError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    try:
        _check_workers(client, address)
        yield client
    finally:
        try:
            client.close()
        finally:
            if cluster is not None:
                cluster.close()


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


def cancel(client: Any, futures: list) -> None:
    """Ctrl-C: the cluster's tasks of this run are cancelled, not left running for nobody."""
    try:
        client.cancel(list(futures), force=True)
    except Exception:  # noqa: BLE001 - the connection may be gone already; nothing else to do
        pass
