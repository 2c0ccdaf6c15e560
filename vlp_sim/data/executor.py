"""Where shard tasks run: in this process, a local process pool, or a Dask cluster.

:func:`run_tasks` yields each task's result as it completes; only the caller
writes files, so workers need no shared file system. :class:`loopback_cluster`
starts a real ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 for
tests, benchmarks and trying ``--scheduler`` on one machine.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ..errors import VlpSimError

__all__ = ["run_tasks", "loopback_cluster", "check_reachable"]

def _set_threads(workers: int) -> None:
    try:
        import drjit as dr
        dr.set_thread_count(max(1, (os.cpu_count() or 1) // max(1, workers)))
    except Exception:  # noqa: BLE001 - thread count is a tuning knob only
        pass


def _pool_init(workers: int) -> None:
    _set_threads(workers)


def run_tasks(fn, cfg, tasks: list, workers: int = 1, scheduler: str | None = None):
    """Run ``fn(cfg, task)`` for each task; yield results as they complete.

    Parameters
    ----------
    fn : callable
        A module-level function (so that worker processes can import it).
    cfg : object
        Picklable config passed to every call.
    tasks : list
        Task keys (shard numbers).
    workers : int
        Local processes (1 = in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://HOST:PORT``).
    """
    if not tasks:
        return
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise VlpSimError("--scheduler needs Dask: pip install 'vlp_sim[dask]'") from None
        check_reachable(scheduler)
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError) as exc:
            raise VlpSimError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            futures = [client.submit(fn, cfg, t, key=f"vlp-{cfg.digest()[:12]}-{fn.__name__}-{t}", pure=False)
                       for t in tasks]
            for fut in as_completed(futures):
                yield fut.result()
                fut.release()
        finally:
            client.close()
        return
    if workers <= 1:
        for t in tasks:
            yield fn(cfg, t)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # spawn: a forked child would inherit Dr.Jit's LLVM threads in an unknown state.
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_pool_init, initargs=(workers,)) as ex:
        pending = {ex.submit(fn, cfg, t) for t in tasks[: 2 * workers]}
        queue = list(tasks[2 * workers:])
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                if queue:
                    pending.add(ex.submit(fn, cfg, queue.pop(0)))
                yield f.result()


class loopback_cluster:
    """A Dask scheduler and ``n_workers`` single-threaded workers on 127.0.0.1.

    Started with the ``dask scheduler`` / ``dask worker`` command lines (as on a real
    cluster) for tests, benchmarks and trying ``--scheduler`` on one machine::

        with loopback_cluster(2) as address:
            generate_dataset(cfg, out, scheduler=address)
    """

    def __init__(self, n_workers: int = 2, timeout_s: float = 60.0):
        self.n_workers = n_workers
        self.timeout_s = timeout_s
        self.procs: list = []

    def __enter__(self) -> str:
        import shutil
        import socket
        import subprocess

        dask = Path(sys.executable).with_name("dask")
        if not dask.exists():
            found = shutil.which("dask")
            if not found:
                raise VlpSimError("the `dask` command is missing: pip install 'vlp_sim[dask]'")
            dask = Path(found)
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        self.address = f"tcp://127.0.0.1:{port}"
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        try:
            self.procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                                "--no-dashboard"], **quiet))
            deadline = time.time() + self.timeout_s
            while True:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    break
                except OSError:
                    if time.time() > deadline:
                        raise VlpSimError("the loopback Dask scheduler did not start") from None
                    time.sleep(0.2)
            for i in range(self.n_workers):
                self.procs.append(subprocess.Popen([str(dask), "worker", self.address, "--nworkers", "1",
                                                    "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"], **quiet))
            from distributed import Client
            with Client(self.address, timeout=self.timeout_s) as c:
                c.wait_for_workers(self.n_workers, timeout=self.timeout_s)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self.address

    def __exit__(self, *exc) -> bool:
        import subprocess

        for p in self.procs[::-1]:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        self.procs = []
        return False


def check_reachable(address: str) -> None:
    """Fail fast, in one line, when nothing listens at a ``tcp://HOST:PORT`` address."""
    import socket
    from urllib.parse import urlparse

    u = urlparse(address if "://" in address else f"tcp://{address}")
    if u.scheme not in ("tcp", "tls") or not u.hostname or not u.port:
        raise VlpSimError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((u.hostname, u.port), timeout=5).close()
    except OSError as exc:
        raise VlpSimError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
