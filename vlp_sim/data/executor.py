"""Where shard tasks run: in this process, a local process pool, or a Dask cluster.

:func:`run_tasks` yields each task's result as it completes; only the caller
writes files, so workers need no shared file system. :class:`loopback_cluster`
starts a real ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 for
tests, benchmarks and trying ``--scheduler`` on one machine.
"""
from __future__ import annotations

import itertools
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import VlpSimError

__all__ = ["run_tasks", "loopback_cluster", "check_reachable", "check_scheduler", "parse_scheduler_address",
           "process_pool", "SCHEDULER_TIMEOUT_S", "SCHEDULER_USAGE"]

#: Default limit (s) on reaching a Dask scheduler: the TCP connection, its
#: handshake and the first worker joining each get this long (``--scheduler-timeout``).
SCHEDULER_TIMEOUT_S = 30.0
#: How a scheduler address is written.
SCHEDULER_USAGE = "expected tcp://HOST:PORT (or tls://HOST:PORT) with a port in 1-65535, e.g. tcp://127.0.0.1:8786"
_END = object()


def _set_threads(workers: int) -> None:
    try:
        import drjit as dr
        dr.set_thread_count(max(1, (os.cpu_count() or 1) // max(1, workers)))
    except Exception:  # noqa: BLE001 - thread count is a tuning knob only
        pass


def _watch_parent(parent_pid: int) -> None:
    """Make this worker process end when its parent does (``kill -9`` of the command included).

    On Linux the kernel sends SIGKILL on the parent's death (``prctl(PR_SET_PDEATHSIG)``);
    everywhere a daemon thread also checks once a second that the parent is
    still ours (an orphan is re-parented, so ``getppid()`` changes).
    """
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass   # the thread below still ends us
    if os.getppid() != parent_pid:   # the parent died before prctl took effect
        os._exit(1)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="vlp-sim-parent-watch", daemon=True).start()


def _pool_init(workers: int, parent_pid: int | None = None) -> None:
    import signal

    # Ctrl-C reaches the whole process group: the parent handles it and stops the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent_pid is not None:
        _watch_parent(parent_pid)
    _set_threads(workers)


@contextmanager
def process_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes that never outlive this one.

    Each worker watches its parent (:func:`_watch_parent`) and ignores SIGINT; on
    any exception in the ``with`` block (Ctrl-C, a failed task, the consumer
    closing a generator) the pending work is cancelled and the workers are
    terminated at once instead of finishing their current task.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    before = set(mp.active_children())
    # spawn: a forked child would inherit Dr.Jit's LLVM threads in an unknown state.
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_pool_init, initargs=(workers, os.getpid()))
    try:
        yield ex
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        mine = [p for p in mp.active_children() if p not in before]
        for p in mine:
            p.terminate()
        for p in mine:
            p.join(5.0)
            if p.is_alive():
                p.kill()
        raise
    else:
        ex.shutdown(wait=True)


def run_tasks(fn, cfg, tasks: list, workers: int = 1, scheduler: str | None = None,
              scheduler_timeout_s: float | None = None):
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
    scheduler_timeout_s : float, optional
        Limit (s) on connecting, the handshake and the first worker joining
        (default :data:`SCHEDULER_TIMEOUT_S`).

    Notes
    -----
    At most ``2 x workers`` tasks (local) or ``2 x threads`` tasks (Dask, at
    least 16) are submitted ahead of the results, so a run of a million shards
    costs no more to start than one of ten. On Dask the config is scattered to
    the workers once and the client fetches results from the workers directly
    (:func:`_direct_to_workers`), so the scheduler carries only task messages.
    """
    if not tasks:
        return
    if scheduler:
        yield from _run_dask(fn, cfg, tasks, scheduler, scheduler_timeout_s or SCHEDULER_TIMEOUT_S)
        return
    if workers <= 1:
        for t in tasks:
            yield fn(cfg, t)
        return
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    with process_pool(workers) as ex:
        it = iter(tasks)
        pending = {ex.submit(fn, cfg, t) for t in itertools.islice(it, 2 * workers)}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(it, _END)
                if nxt is not _END:
                    pending.add(ex.submit(fn, cfg, nxt))
                try:
                    result = f.result()
                except BrokenProcessPool:
                    raise VlpSimError("a worker process died (killed, or out of memory?); run the same command "
                                      "again to resume") from None
                yield result


def _run_dask(fn, cfg, tasks, scheduler: str, timeout_s: float):
    try:
        from distributed import as_completed
    except ImportError:
        raise VlpSimError("--scheduler needs Dask: pip install 'vlp_sim[dask]'") from None
    check_scheduler(scheduler, timeout_s)
    client = _connect(scheduler, timeout_s)
    try:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (TimeoutError, OSError):
            raise VlpSimError(f"no Dask worker joined the scheduler at {scheduler} within {timeout_s:g} s "
                              "(--scheduler-timeout)") from None
        window = max(16, 2 * sum(client.nthreads().values()))
        it = iter(tasks)
        prefix = f"vlp-{cfg.digest()[:12]}-{fn.__name__}"
        # The config goes to each worker once (a worker that joins later fetches it from a
        # peer), not inside every task: a hall's config pickles to ~50 kB, as much as a
        # shard of small frames returns (benchmarks/bench_cluster.py).
        try:
            cfg_ref = client.scatter(cfg, broadcast=True, hash=False)
        except OSError:
            # The workers cannot be reached from here (NAT, a firewall): let the scheduler
            # relay everything, results included, rather than time out on every shard.
            client.direct_to_workers = False
            cfg_ref = client.scatter(cfg, broadcast=True, hash=False, direct=False)

        def submit(t):
            return client.submit(fn, cfg_ref, t, key=f"{prefix}-{t}", pure=False)

        ac = as_completed([submit(t) for t in itertools.islice(it, window)], loop=client.loop)
        for fut in ac:
            nxt = next(it, _END)
            if nxt is not _END:
                ac.add(submit(nxt))
            yield fut.result()
            fut.release()
    finally:
        client.close()


def _direct_to_workers() -> bool:
    """Whether the client fetches results from the workers themselves (default: yes).

    distributed's default (``distributed.client.direct-to-workers: null``) has the
    scheduler fetch each result and relay it: every shard's frames (~0.7 MB a
    2048 x 1536 frame) would cross the scheduler twice and load its one event
    loop with all of the cluster's output. Direct fetching leaves the scheduler
    only task messages (benchmarks/bench_cluster.py measures both). Where the
    workers cannot be reached from the submitting machine, the first transfer
    (scattering the config) fails and :func:`_run_dask` falls back to relaying;
    ``DASK_DISTRIBUTED__CLIENT__DIRECT_TO_WORKERS=False`` (or the same key in a
    Dask config file) skips the attempt: an explicit setting wins.
    """
    import dask

    setting = dask.config.get("distributed.client.direct-to-workers", None)
    return True if setting is None else bool(setting)


def _connect(address: str, timeout_s: float):
    """A Dask ``Client``, or a one-line error within ``timeout_s`` (+5 s) whatever the peer does.

    distributed's own ``timeout`` covers the TCP connection but not the read of
    the peer's handshake, which waits forever on a service that accepts and stays
    silent; :func:`check_scheduler` tests for that first, and the connection is
    made in a thread given a deadline as well.
    """
    import threading

    from distributed import Client

    box: dict = {}

    def target():
        try:
            box["client"] = Client(address, timeout=timeout_s, set_as_default=False,
                                   direct_to_workers=_direct_to_workers())
        except BaseException as exc:  # noqa: BLE001 - reported below, in this thread
            box["error"] = exc

    t = threading.Thread(target=target, name="vlp-sim-dask-connect", daemon=True)
    t.start()
    t.join(timeout_s + 5.0)
    if t.is_alive():
        raise VlpSimError(f"the Dask scheduler at {address} did not complete the connection within {timeout_s:g} s "
                          "(--scheduler-timeout)")
    if "error" in box:
        exc = box["error"]
        msg = " ".join(str(exc).split())[:200]
        raise VlpSimError(f"cannot connect to the Dask scheduler at {address}: {type(exc).__name__}: {msg}")
    return box["client"]


class loopback_cluster:
    """A Dask scheduler and ``n_workers`` single-threaded workers on 127.0.0.1.

    Started with the ``dask scheduler`` / ``dask worker`` command lines (as on a real
    cluster) for tests, benchmarks and trying ``--scheduler`` on one machine::

        with loopback_cluster(2) as address:
            generate_dataset(cfg, out, scheduler=address)

    Parameters
    ----------
    n_workers : int
        ``dask worker`` processes (each a nanny and its worker process, one thread).
    timeout_s : float
        Limit (s) on the scheduler starting and the workers joining.
    memory_limit : str, optional
        ``--memory-limit`` of each worker (e.g. ``"2GiB"``; default: Dask's, the
        machine's memory shared out).
    log_dir : path, optional
        Folder for ``scheduler.log`` and ``worker-N.log`` (default: discarded).

    Notes
    -----
    Each command runs in its own process group, and leaving the block (normally
    or by an exception) ends every group, nannies' worker processes included:
    SIGTERM, then SIGKILL to what is left after 20 s. ``procs`` holds the
    ``Popen`` objects (scheduler first) while the block runs.
    """

    def __init__(self, n_workers: int = 2, timeout_s: float = 60.0, memory_limit: str | None = None,
                 log_dir: str | Path | None = None):
        self.n_workers = n_workers
        self.timeout_s = timeout_s
        self.memory_limit = memory_limit
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.procs: list = []
        self._logs: list = []

    def _start(self, args: list, log: str):
        import subprocess

        if self.log_dir is None:
            out = subprocess.DEVNULL
        else:
            out = open(self.log_dir / log, "wb")  # noqa: SIM115 - closed in __exit__
            self._logs.append(out)
        # A session of its own: __exit__ ends the whole group (a nanny's worker process too).
        self.procs.append(subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                           start_new_session=True))

    def __enter__(self) -> str:
        import shutil
        import socket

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
        try:
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
            self._start([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                        "scheduler.log")
            deadline = time.time() + self.timeout_s
            while True:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    break
                except OSError:
                    if time.time() > deadline:
                        raise VlpSimError("the loopback Dask scheduler did not start") from None
                    time.sleep(0.2)
            limit = [] if self.memory_limit is None else ["--memory-limit", str(self.memory_limit)]
            for i in range(self.n_workers):
                self._start([str(dask), "worker", self.address, "--host", "127.0.0.1", "--nworkers", "1",
                             "--nthreads", "1", "--no-dashboard", "--name", f"w{i}", *limit], f"worker-{i}.log")
            from distributed import Client
            with Client(self.address, timeout=self.timeout_s) as c:
                c.wait_for_workers(self.n_workers, timeout=self.timeout_s)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self.address

    def __exit__(self, *exc) -> bool:
        import signal

        def signal_groups(sig):
            for p in self.procs:
                try:
                    os.killpg(p.pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass   # the group is gone already

        # Workers first, so that they do not try to reconnect to a vanished scheduler.
        for p in self.procs[:0:-1] + self.procs[:1]:
            if p.poll() is None:
                p.terminate()
        signal_groups(signal.SIGTERM)
        deadline = time.monotonic() + 20.0
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: killed below
                pass
        signal_groups(signal.SIGKILL)   # a nanny's worker left behind, or a command that ignored SIGTERM
        for p in self.procs:
            p.wait()
        for f in self._logs:
            f.close()
        self.procs, self._logs = [], []
        return False


def parse_scheduler_address(address) -> tuple[str, str, int]:
    """``(scheme, host, port)`` of a ``tcp://HOST:PORT`` (or ``tls://``) address.

    Raises
    ------
    VlpSimError
        ``--scheduler: expected tcp://HOST:PORT ...`` (:data:`SCHEDULER_USAGE`) for a
        missing or out-of-range port, another scheme, a path or a missing host.
    """
    from urllib.parse import urlparse

    if not isinstance(address, str) or not address.strip():
        raise VlpSimError(f"--scheduler: {SCHEDULER_USAGE}; got {address!r}")
    text = address.strip()
    try:
        u = urlparse(text if "://" in text else f"tcp://{text}")
        port = u.port
    except ValueError:   # a port out of range, an unclosed IPv6 bracket
        raise VlpSimError(f"--scheduler: {SCHEDULER_USAGE}; got {address!r}") from None
    if (u.scheme not in ("tcp", "tls") or not u.hostname or port is None or not 1 <= port <= 65535
            or u.path not in ("", "/") or u.query or u.fragment or u.username or u.password):
        raise VlpSimError(f"--scheduler: {SCHEDULER_USAGE}; got {address!r}")
    return u.scheme, u.hostname, port


def check_reachable(address: str, timeout_s: float = SCHEDULER_TIMEOUT_S) -> None:
    """Fail fast, in one line, when the address is malformed or nothing listens there."""
    import socket

    _scheme, host, port = parse_scheduler_address(address)
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise VlpSimError(f"cannot reach the Dask scheduler at {address}: {exc.strerror or exc}") from None


def check_scheduler(address: str, timeout_s: float = SCHEDULER_TIMEOUT_S) -> None:
    """Check, within ``timeout_s``, that a Dask scheduler answers at ``address``.

    A Dask server sends its handshake first, framed by an 8-byte length; for
    ``tcp://`` this connects and waits for that header, so a service that accepts
    and stays silent (or speaks something else) is refused in one line instead of
    hanging the run. For ``tls://`` only the TCP connection is tested here (the
    handshake needs the cluster's certificates); :func:`run_tasks` bounds the rest.
    """
    import socket
    import struct

    if not (isinstance(timeout_s, (int, float)) and 0 < timeout_s <= 3600):
        raise VlpSimError(f"--scheduler-timeout: expected seconds in (0, 3600], got {timeout_s!r}")
    scheme, host, port = parse_scheduler_address(address)
    deadline = time.monotonic() + timeout_s
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as exc:
        why = "timed out" if isinstance(exc, socket.timeout) else (exc.strerror or str(exc))
        raise VlpSimError(f"cannot reach the Dask scheduler at {address}: {why} "
                          f"(within {timeout_s:g} s, --scheduler-timeout)") from None
    with sock:
        if scheme != "tcp":
            return
        head = b""
        try:
            while len(head) < 8:
                sock.settimeout(max(0.01, deadline - time.monotonic()))
                b = sock.recv(8 - len(head))
                if not b:
                    break
                head += b
        except socket.timeout:
            raise VlpSimError(f"{address} accepted the connection but sent no Dask handshake within {timeout_s:g} s: "
                              "is it a Dask scheduler? (--scheduler-timeout)") from None
        except OSError as exc:
            raise VlpSimError(f"cannot reach the Dask scheduler at {address}: {exc.strerror or exc}") from None
        if len(head) < 8:
            raise VlpSimError(f"{address} closed the connection without a Dask handshake: not a Dask scheduler")
        (n,) = struct.unpack("<Q", head)
        if not 0 < n < (1 << 20):
            raise VlpSimError(f"{address} answered, but not with a Dask handshake: not a Dask scheduler")
