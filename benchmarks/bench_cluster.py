"""Cluster scale: a dataset through a loopback Dask cluster against one local worker, with costs per frame.

    .venv/bin/python benchmarks/bench_cluster.py [--config experiments/hall_dataset.toml] [--frames N]
        [--workers 2] [--memory-limit 2GiB] [--json results/scale/cluster.json] [--txt results/scale/cluster.txt]

Starts ``dask scheduler`` on 127.0.0.1 and ``--workers`` ``dask worker`` processes
(one thread each, ``--memory-limit`` each; :class:`vlp_sim.data.executor.loopback_cluster`),
runs ``vlp-sim dataset CONFIG --scheduler ADDRESS`` as a command, ends the cluster,
then runs ``vlp-sim dataset CONFIG --workers 1`` and compares the two folders file by
file (SHA-256 of every frame, label, table, manifest and the card; ``timing.json``
aside) and checks both with ``vlp-sim validate``.

Measured, per process, from ``/proc`` (Linux) while the run goes on:

* CPU seconds (user + system, the process and its children), from which frames per
  CPU-second of a worker: what a worker with a core to itself renders;
* peak resident memory (``VmHWM`` of each process; a nanny and its worker process
  are counted apart);
* bytes shipped: the pickled size of one task's arguments (what the client sends
  for each shard: the function by reference, the config, the shard number), Dask's
  own count of the result bytes each worker served (``transfer_outgoing_bytes_total``;
  Dask does not compress them by default), and as a check, every byte that crossed
  the loopback interface during the run (``/proc/net/dev``, ``lo``: machine-wide,
  so an upper bound; each byte counted once).

Every process is ended when the script ends, by an error or a signal too (SIGTERM,
SIGINT, SIGHUP become an exception that leaves the cluster's ``with`` block), and the
script checks afterwards that none of the processes it saw is alive.
``--frames N`` runs the first N frames only (a trial run); the committed figures are
of the whole config.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vlp_sim.data.config import load_dataset_config  # noqa: E402
from vlp_sim.data.executor import loopback_cluster  # noqa: E402
from vlp_sim.data.plan import run_dataset_shard  # noqa: E402

VLP = [sys.executable, "-m", "vlp_sim"]
MIB = 1 << 20
#: Seconds the idle cluster is watched before the run.
IDLE_S = 5.0


class Stop(Exception):
    """A signal asked the benchmark to stop (turned into an exception so that cleanup runs)."""


def _on_signal(signum, _frame):
    raise Stop(f"signal {signum}")


def proc_figures(pid: int) -> dict | None:
    """CPU seconds and peak and current RSS (bytes) of one process (None once it is gone)."""
    try:
        p = psutil.Process(pid)
        with p.oneshot():
            cpu = p.cpu_times()
            status = Path(f"/proc/{pid}/status").read_text()
        hwm = int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) * 1024
        rss = int(re.search(r"VmRSS:\s+(\d+) kB", status).group(1)) * 1024
        return {"cpu_s": cpu.user + cpu.system + cpu.children_user + cpu.children_system,
                "peak_rss": hwm, "rss": rss}
    except (psutil.NoSuchProcess, psutil.ZombieProcess, FileNotFoundError, ProcessLookupError):
        return None


class Watch:
    """Keeps the last figures of every process under the given roots (sampled every 0.25 s)."""

    def __init__(self, roots: dict):
        self.roots = roots              # role -> pid
        self.last: dict = {}            # pid -> (role, figures)
        self.seen: set = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def sample(self) -> None:
        for role, pid in self.roots.items():
            try:
                tree = [psutil.Process(pid)]
                tree += tree[0].children(recursive=True)
            except psutil.NoSuchProcess:
                continue
            for k, p in enumerate(tree):
                f = proc_figures(p.pid)
                if f is not None:
                    self.seen.add(p.pid)
                    self.last[p.pid] = (role if k == 0 else f"{role}/child", f)

    def _loop(self) -> None:
        while not self._stop.wait(0.25):
            self.sample()

    def __enter__(self):
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False

    def by_role(self) -> dict:
        """Figures by role; ``ROLE/child`` is the busiest child (a nanny's worker process, not a helper)."""
        out: dict = {}
        for role, f in self.last.values():
            if role not in out or f["cpu_s"] > out[role]["cpu_s"]:
                out[role] = f
        return out


def run_command(args: list, watch_role: str | None = None, extra_roots: dict | None = None) -> dict:
    """Run a command; wall time, its own CPU seconds and peak RSS (from wait4), and what the watch saw."""
    t0 = time.perf_counter()
    p = subprocess.Popen(args, stdin=subprocess.DEVNULL)
    roots = dict(extra_roots or {})
    if watch_role:
        roots[watch_role] = p.pid
    w = Watch(roots)
    try:
        with w:
            _pid, status, ru = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
    except BaseException:
        p.kill()
        p.wait()
        raise
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, args))} exited with {p.returncode}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss": ru.ru_maxrss * 1024, "watch": w}


def digests(d: Path) -> dict:
    """SHA-256 of every file under ``d`` but the timing record."""
    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_file() and p.name != "timing.json":
            h = hashlib.sha256()
            with p.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            out[str(p.relative_to(d))] = h.hexdigest()
    return out


def trial_config(config: Path, frames: int, folder: Path) -> Path:
    """A copy of the config with ``frames = N`` (scene and codebook by shipped name or absolute path)."""
    text = config.read_text()
    new, n = re.subn(r"(?m)^frames\s*=\s*\d+", f"frames = {frames}", text)
    if n != 1:
        raise SystemExit(f"--frames: {config} has no single top-level `frames = N` line")
    new = re.sub(r'(?m)^name\s*=\s*"([^"]*)"', lambda m: f'name = "{m.group(1)}_{frames}"', new, count=1)
    path = folder / config.name
    path.write_text(new)
    return path


def shard_results(out: Path, cfg):
    """Each shard's result as a worker returns it (run_dataset_shard's dict), pickled, rebuilt from the output."""
    from vlp_sim.data.shards import load_manifests

    variant = json.loads((out / "timing.json").read_text())["backend"][0]   # popped before the manifest
    for m in load_manifests(out, cfg):
        result = {"shard": m["shard"], "files": {rel: (out / rel).read_bytes() for rel in sorted(m["files"])},
                  "frame_rows": m["frame_rows"], "led_rows": m["led_rows"], "variant": variant}
        yield pickle.dumps(result, protocol=5)


def loopback_bytes() -> int:
    """Bytes sent over the loopback interface since boot (``/proc/net/dev``; 0 where there is none)."""
    for line in Path("/proc/net/dev").read_text().splitlines():
        name, _, rest = line.partition(":")
        if name.strip() == "lo":
            return int(rest.split()[8])   # transmit bytes
    return 0


def delta(a: dict | None, b: dict | None, key: str) -> float:
    return (b or {}).get(key, 0) - (a or {}).get(key, 0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "experiments" / "hall_dataset.toml")
    ap.add_argument("--frames", type=int, help="run only the first N frames (a trial; not for the committed figures)")
    ap.add_argument("--workers", type=int, default=2, help="dask worker processes (default 2)")
    ap.add_argument("--memory-limit", default="2GiB", help="each worker's --memory-limit (default 2GiB)")
    ap.add_argument("--work", type=Path, help="folder for the two datasets and the logs (default: a temporary one, "
                                              "deleted at the end)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--txt", type=Path)
    args = ap.parse_args()
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, _on_signal)

    tmp = None
    if args.work is None:
        tmp = tempfile.mkdtemp(prefix="bench_cluster_")
        work = Path(tmp)
    else:
        work = args.work
        work.mkdir(parents=True, exist_ok=True)
    seen: set = set()
    try:
        config = args.config.resolve()
        if args.frames:
            config = trial_config(config, args.frames, work)
        cfg = load_dataset_config(config)
        n = cfg.frames
        # What the client ships: the config once per worker (scattered), then for each task the
        # function (by reference), the config's key (a scatter key: a name and 32 hex digits) and the shard.
        config_bytes = len(pickle.dumps(cfg, protocol=5))
        task_bytes = len(pickle.dumps((run_dataset_shard, f"DatasetConfig-{'0' * 32}", cfg.n_shards - 1), protocol=5))
        direct = os.environ.get("DASK_DISTRIBUTED__CLIENT__DIRECT_TO_WORKERS", "default (True)")

        # -- the cluster run --------------------------------------------------------------------------
        out_c, out_l = work / "cluster", work / "local"
        for d in (out_c, out_l):
            if d.exists():
                shutil.rmtree(d)
        lc = loopback_cluster(args.workers, memory_limit=args.memory_limit, log_dir=work / "logs")
        with lc as addr:
            pids = [p.pid for p in lc.procs]          # scheduler, then each worker's nanny
            roots = {"scheduler": pids[0]} | {f"worker-{i}": pid for i, pid in enumerate(pids[1:])}
            idle = Watch(roots)
            idle.sample()
            time.sleep(IDLE_S)   # the scheduler's and workers' own ticking, to subtract from their CPU below
            before = Watch(roots)
            before.sample()
            seen |= before.seen
            lo0 = loopback_bytes()
            run = run_command([*VLP, "dataset", str(config), "--out", str(out_c), "--scheduler", addr],
                              watch_role="client", extra_roots=roots)
            seen |= run["watch"].seen
            lo1 = loopback_bytes()
            after = Watch(roots)
            after.sample()
            from distributed import Client
            with Client(addr, timeout=30) as c:
                served = c.run(lambda dask_worker: dask_worker.transfer_outgoing_bytes_total)
                limits = c.run(lambda dask_worker: dask_worker.memory_manager.memory_limit)
                names = c.run(lambda dask_worker: dask_worker.name)
            addrs = {int(str(v)[1:]): k for k, v in names.items()}    # "w0" -> worker 0's address
        b, a = before.by_role(), after.by_role()
        workers = []
        for i in range(args.workers):
            nanny, proc = f"worker-{i}", f"worker-{i}/child"
            workers.append({
                "cpu_s": round(delta(b.get(proc), a.get(proc), "cpu_s"), 2),
                "peak_rss_mib": round(a[proc]["peak_rss"] / MIB, 1),
                "nanny_peak_rss_mib": round(a[nanny]["peak_rss"] / MIB, 1),
                "result_bytes_served": int(served[addrs[i]]),
            })
        idle_rate = delta(idle.by_role()["scheduler"], b["scheduler"], "cpu_s") / IDLE_S
        sched = {"cpu_s": round(delta(b["scheduler"], a["scheduler"], "cpu_s"), 2),
                 "idle_cpu_s_per_s": round(idle_rate, 4),
                 "cpu_s_above_idle": round(delta(b["scheduler"], a["scheduler"], "cpu_s") - idle_rate * run["wall_s"], 2),
                 "peak_rss_mib": round(a["scheduler"]["peak_rss"] / MIB, 1)}
        worker_cpu = sum(w["cpu_s"] for w in workers)
        cluster = {"wall_s": round(run["wall_s"], 2), "frames_per_s": round(n / run["wall_s"], 3),
                   "frames_per_s_per_worker": round(n / run["wall_s"] / args.workers, 3),
                   "worker_cpu_s": round(worker_cpu, 1),
                   "frames_per_worker_cpu_s": round(n / worker_cpu, 3),
                   "workers": workers, "scheduler": sched,
                   "client": {"cpu_s": round(run["cpu_s"], 2), "peak_rss_mib": round(run["peak_rss"] / MIB, 1)},
                   "dask_result_bytes_served": int(sum(served.values())),   # Dask's sizeof: sampled, an estimate
                   "loopback_bytes": lo1 - lo0,
                   "memory_limit_bytes": sorted(set(limits.values()))}

        # -- one local worker -----------------------------------------------------------------------
        loc = run_command([*VLP, "dataset", str(config), "--out", str(out_l), "--workers", "1"], watch_role="local")
        seen |= loc["watch"].seen
        local = {"wall_s": round(loc["wall_s"], 2), "frames_per_s": round(n / loc["wall_s"], 3),
                 "cpu_s": round(loc["cpu_s"], 1), "frames_per_cpu_s": round(n / loc["cpu_s"], 3),
                 "peak_rss_mib": round(loc["peak_rss"] / MIB, 1)}

        # -- the same bytes? --------------------------------------------------------------------------
        dc, dl = digests(out_c), digests(out_l)
        differ = sorted(k for k in dc.keys() | dl.keys() if dc.get(k) != dl.get(k))
        card_c = json.loads((out_c / "card.json").read_text())["integrity"]["shard_manifests"]
        card_l = json.loads((out_l / "card.json").read_text())["integrity"]["shard_manifests"]
        valid = {}
        for name, d in (("cluster", out_c), ("local", out_l)):
            r = subprocess.run([*VLP, "validate", str(d)], capture_output=True, text=True)
            valid[name] = r.returncode == 0
        frame_files = [k for k in dc if k.startswith("frames/")]
        bytes_out = sum((out_c / k).stat().st_size for k in dc)
        frame_bytes = sum((out_c / k).stat().st_size for k in frame_files)
        shards_bytes = sum((out_c / k).stat().st_size for k in dc if k.startswith("shards/"))
        result_bytes = [len(r) for r in shard_results(out_c, cfg)]
        same = {"files_compared": len(dc), "frame_and_label_files": len(frame_files),
                "differing_files": differ[:20], "identical": not differ and len(dc) == len(dl),
                "manifests_digest_cluster": card_c["sha256"], "manifests_digest_local": card_l["sha256"],
                "validate_ok": valid}
    finally:
        # The cluster's `with` block has ended every group it started; check nothing is left.
        time.sleep(0.5)
        left = sorted(pid for pid in seen if psutil.pid_exists(pid)
                      and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if left:
        print(f"processes left running: {left}", file=sys.stderr)

    # -- per frame, and what 100 workers would need ----------------------------------------------------
    per_frame = {
        "task_arguments_bytes": round(task_bytes / cfg.shard_size, 1),
        "config_bytes_once_per_worker": config_bytes,
        "result_bytes": round(sum(result_bytes) / n, 1),
        "result_bytes_dask_estimate": round(cluster["dask_result_bytes_served"] / n, 1),
        "loopback_bytes": round(cluster["loopback_bytes"] / n, 1),
        "written_bytes": round(bytes_out / n, 1),
        "frame_and_label_bytes": round(frame_bytes / n, 1),
        "manifest_bytes": round(shards_bytes / n, 1),
        "client_cpu_s": round(cluster["client"]["cpu_s"] / n, 5),
        "scheduler_cpu_s": round(max(0.0, sched["cpu_s_above_idle"]) / n, 5),
        "worker_cpu_s": round(worker_cpu / n, 4),
    }
    rate_core = 100 * cluster["frames_per_worker_cpu_s"]    # a core per worker
    rate_here = 100 * cluster["frames_per_s_per_worker"]    # as fast as each worker ran here
    peak = max(w["peak_rss_mib"] + w["nanny_peak_rss_mib"] for w in workers)

    def need(rate):
        return {"frames_per_s": round(rate, 1), "tasks_per_s": round(rate / cfg.shard_size, 2),
                "into_client_MB_s": round(rate * per_frame["result_bytes"] / 1e6, 1),
                "tasks_out_MB_s": round(rate * per_frame["task_arguments_bytes"] / 1e6, 3),
                "all_traffic_MB_s": round(rate * per_frame["loopback_bytes"] / 1e6, 1),
                "disk_write_MB_s": round(rate * per_frame["written_bytes"] / 1e6, 1),
                "client_cores": round(rate * per_frame["client_cpu_s"], 2),
                "scheduler_cores": round(rate * per_frame["scheduler_cpu_s"], 3),
                "dataset_GB_per_hour": round(rate * 3600 * per_frame["written_bytes"] / 1e9, 1)}

    res = {
        "config": str(args.config.relative_to(ROOT)) if args.config.resolve().is_relative_to(ROOT) else str(args.config),
        "frames": n, "shards": cfg.n_shards, "frames_per_shard": cfg.shard_size, "frames_per_pose": cfg.frames_per_pose,
        "camera": f"{cfg.scene.camera.width} x {cfg.scene.camera.height}", "seed": cfg.seed,
        "dask_workers": args.workers, "threads_per_worker": 1, "memory_limit": args.memory_limit,
        "direct_to_workers": direct,
        "cluster": cluster, "local_1_worker": local, "same_bytes": same, "per_frame": per_frame,
        "processes_left": len(left),
        "extrapolation_100_workers": {
            "memory_per_worker_MiB": peak, "memory_total_GiB": round(100 * peak / 1024, 1),
            "at_one_core_per_worker": need(rate_core), "at_the_rate_measured_here": need(rate_here)},
        "machine": f"{os.cpu_count()} cores shared with other jobs; {platform.processor() or platform.machine()}",
        "trial": bool(args.frames),
    }
    text = summary(res)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    if args.txt:
        args.txt.parent.mkdir(parents=True, exist_ok=True)
        args.txt.write_text(text + "\n")
    return 0 if same["identical"] and all(valid.values()) and not left else 1


def summary(r: dict) -> str:
    c, loc, pf, x = r["cluster"], r["local_1_worker"], r["per_frame"], r["extrapolation_100_workers"]
    s = r["same_bytes"]
    lines = [
        f"{r['config']}: {r['frames']} frames of {r['camera']} ({r['shards']} shards of {r['frames_per_shard']}, "
        f"{r['frames_per_pose']} per pose), seed {r['seed']}{' [TRIAL]' if r['trial'] else ''}",
        f"Dask on loopback: {r['dask_workers']} workers x 1 thread, --memory-limit {r['memory_limit']}, "
        f"direct_to_workers {r['direct_to_workers']}",
        "",
        f"cluster   {c['wall_s']:8.1f} s  {c['frames_per_s']:.3f} frames/s = {c['frames_per_s_per_worker']:.3f} per worker"
        f"; {c['frames_per_worker_cpu_s']:.3f} frames per worker CPU-second",
        f"local x1  {loc['wall_s']:8.1f} s  {loc['frames_per_s']:.3f} frames/s; {loc['frames_per_cpu_s']:.3f} frames per "
        f"CPU-second",
        f"same bytes: {s['identical']} ({s['files_compared']} files, {s['frame_and_label_files']} frame + label files; "
        f"manifests digest {s['manifests_digest_cluster'][:16]} / {s['manifests_digest_local'][:16]}; validate "
        f"{s['validate_ok']})",
        "",
        "memory (peak RSS): " + "; ".join(f"worker {i} {w['peak_rss_mib']:.0f} MiB + nanny {w['nanny_peak_rss_mib']:.0f}"
                                         for i, w in enumerate(c["workers"]))
        + f"; scheduler {c['scheduler']['peak_rss_mib']:.0f} MiB; client {c['client']['peak_rss_mib']:.0f} MiB; "
          f"local x1 {loc['peak_rss_mib']:.0f} MiB",
        f"bytes per frame: task arguments {pf['task_arguments_bytes']:.1f} B (client to scheduler to worker; the "
        f"config, {pf['config_bytes_once_per_worker'] / 1e3:.1f} kB, once per worker), "
        f"results {pf['result_bytes'] / 1e3:.1f} kB (worker to client, pickled; Dask's sampled estimate "
        f"{pf['result_bytes_dask_estimate'] / 1e3:.1f} kB); all loopback traffic "
        f"{pf['loopback_bytes'] / 1e3:.1f} kB; written {pf['written_bytes'] / 1e3:.1f} kB",
        f"CPU per frame: worker {pf['worker_cpu_s']:.3f} s, client {pf['client_cpu_s'] * 1e3:.2f} ms, "
        f"scheduler {pf['scheduler_cpu_s'] * 1e3:.3f} ms above its idle {c['scheduler']['idle_cpu_s_per_s'] * 1e3:.0f} ms/s",
        "",
        f"100 workers: {x['memory_per_worker_MiB']:.0f} MiB each (worker + nanny), {x['memory_total_GiB']:.1f} GiB in all",
    ]
    for k, label in (("at_one_core_per_worker", "a core per worker"), ("at_the_rate_measured_here", "rate seen here")):
        e = x[k]
        lines.append(f"  {label}: {e['frames_per_s']} frames/s, {e['tasks_per_s']} tasks/s; into the client "
                     f"{e['into_client_MB_s']} MB/s, task arguments {e['tasks_out_MB_s']} MB/s, all traffic "
                     f"{e['all_traffic_MB_s']} MB/s; "
                     f"disk {e['disk_write_MB_s']} MB/s ({e['dataset_GB_per_hour']} GB/h); client "
                     f"{e['client_cores']} cores, scheduler {e['scheduler_cores']} cores")
    lines.append(f"processes left after teardown: {r['processes_left']}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
