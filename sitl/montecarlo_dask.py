"""Monte Carlo chunks on a Dask cluster (``mavguide-sitl montecarlo --dask local:N | tcp://HOST:PORT``).

Needs the ``dask`` extra (``pip install 'mavguide[dask]'``: dask and distributed); without it
:func:`dask_executor` raises a MonteCarloError saying so. ``local:N`` starts a LocalCluster of N worker
processes (one thread each) on this machine and stops it afterwards; ``tcp://HOST:PORT`` (or
``tls://``) connects to a running scheduler, whose workers must have mavguide installed.

The chunks go through ``Client.get_executor()``, a ``concurrent.futures.Executor``, to
:func:`sitl.montecarlo.run_campaign` like any other executor; a run's result depends on (seed, run
index) only, so a cluster flies the same runs as the process pool (tested).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from dataclasses import dataclass

from sitl.montecarlo import MonteCarloError

INSTALL_HINT = "pip install 'mavguide[dask]' (dask and distributed)"
CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class DaskSpec:
    """``local`` with ``workers`` processes, or ``address`` of a running scheduler."""

    workers: int = 0
    address: str = ""

    def describe(self) -> str:
        return f"Dask LocalCluster of {self.workers} workers" if self.address == "" else \
            f"Dask scheduler {self.address}"


def parse_dask_spec(text: str) -> DaskSpec:
    """argparse type of ``--dask``: ``local:N`` (N >= 1) or ``tcp://HOST:PORT`` / ``tls://HOST:PORT``."""
    t = text.strip()
    if t.startswith("local:"):
        try:
            n = int(t[len("local:"):])
        except ValueError:
            n = 0
        if n < 1:
            raise argparse.ArgumentTypeError(f"expected local:N with N >= 1 workers, got {text!r}")
        return DaskSpec(workers=n)
    for scheme in ("tcp://", "tls://"):
        if t.startswith(scheme):
            host, _, port = t[len(scheme):].rpartition(":")
            if host and port.isdigit() and 0 < int(port) < 65536:
                return DaskSpec(address=t)
    raise argparse.ArgumentTypeError(
        f"expected local:N (a LocalCluster of N workers) or tcp://HOST:PORT (a running scheduler), "
        f"got {text!r}")


def require_dask() -> None:
    """MonteCarloError with the install command when dask or distributed is missing."""
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
    except ImportError:
        raise MonteCarloError(f"--dask needs Dask, which is not installed: {INSTALL_HINT}") from None


@contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """The LocalCluster's worker processes are started with SIGINT ignored (inherited): Ctrl-C in the
    terminal reaches the whole process group, and only this process handles it (it stops the
    cluster), as with the process pool: no traceback from every worker."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def dask_executor(spec: DaskSpec) -> Iterator[tuple[Executor, int, str]]:
    """(executor, number of workers, description) on the cluster of ``spec``; a LocalCluster started
    here is closed on exit (also after Ctrl-C or a failed chunk)."""
    require_dask()
    from distributed import Client, LocalCluster

    cluster = None
    client = None
    try:
        if spec.address == "":
            with _workers_ignore_ctrl_c():
                try:
                    cluster = LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", silence_logs=logging.ERROR,
                                           # no dashboard; the scheduler's HTTP server on a free port
                                           dashboard_address="127.0.0.1:0",
                                           scheduler_kwargs={"dashboard": False})
                except OSError as e:
                    raise MonteCarloError(f"cannot start a Dask LocalCluster: {e}") from None
            client = Client(cluster)
        else:
            try:
                client = Client(spec.address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as e:
                raise MonteCarloError(f"cannot reach the Dask scheduler at {spec.address}: {e}") from None
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError):
            raise MonteCarloError(f"{spec.describe()}: no worker within {CONNECT_TIMEOUT_S:g} s") from None
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        yield client.get_executor(), workers, spec.describe()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
