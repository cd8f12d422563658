"""Soak: many episodes (resets included) on one env, watching for leaks of memory, file descriptors, processes and
temporary files.

    python benchmarks/soak.py --backend sumo --episodes 10000
    python benchmarks/soak.py --backend sumo --isolation subprocess --episodes 2000
    python benchmarks/soak.py --backend highway --episodes 10000 --time-limit 3 --warmup 5
    python benchmarks/soak.py --churn 100          # only create/close envs (in-process and subprocess isolation)

Each episode is ``reset(seed=i)`` then seeded random actions until it ends. A row is printed after creating the
env, every ``--report-every`` episodes and after ``close()``: resident memory of this process (``VmRSS`` from
``/proc/self/status``; psutil is not needed) and of the env's worker process (``isolation="subprocess"``), open
file descriptors (``/proc/self/fd``), child processes (``/proc/*/stat`` whose parent is this process; the count
includes multiprocessing's resource tracker, one per process, started before the first row) and entries in a
private ``TMPDIR`` (the env's temporary files). ``--churn N`` creates and closes N envs of each isolation
first. The run fails (exit status 1) if after ``close()`` there are more child processes, file descriptors or
temporary entries than before the env was created, or if resident memory grew by more than ``--max-growth-mib``
between the first report after warm-up (episode ``--report-every``) and the end.

Linux only (``/proc``). Run long soaks in the background, niced: ``nice -n 10 python benchmarks/soak.py ... &``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from multiprocessing import resource_tracker
from pathlib import Path

import numpy as np


def rss_mib(pid: int | str = "self") -> float:
    """Resident set size (MiB) of a process, from ``/proc/<pid>/status``; NaN if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def children(pid: int | None = None) -> list[int]:
    """Live (non-zombie) processes whose parent is ``pid`` (default: this process)."""
    pid = os.getpid() if pid is None else pid
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if int(ppid) == pid and state != "Z":
            found.append(int(entry))
    return sorted(found)


def temp_entries() -> int:
    return len(os.listdir(tempfile.gettempdir()))


class Report:
    """Prints the table rows and keeps them for the verdict."""

    HEADER = ("| point | episodes | steps | wall s | RSS MiB | worker RSS MiB | open fds | children | temp entries |\n"
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.start = time.perf_counter()
        print(self.HEADER, flush=True)

    def add(self, point: str, episodes: int = 0, steps: int = 0, worker: int | None = None) -> dict:
        row = {"point": point, "episodes": episodes, "steps": steps, "wall": time.perf_counter() - self.start,
               "rss": rss_mib(), "worker_rss": rss_mib(worker) if worker else float("nan"), "fds": open_fds(),
               "children": len(children()), "temp": temp_entries()}
        self.rows.append(row)
        worker_text = f"{row['worker_rss']:.1f}" if worker else "-"
        print(f"| {point} | {episodes} | {steps} | {row['wall']:.0f} | {row['rss']:.1f} | {worker_text} | "
              f"{row['fds']} | {row['children']} | {row['temp']} |", flush=True)
        return row


def worker_pid(env) -> int | None:
    process = getattr(env.unwrapped._backend, "_process", None)
    return process.pid if process is not None else None


def soak(args: argparse.Namespace) -> bool:
    import gymnasium as gym

    import intersection_gym  # noqa: F401 - registers the env

    overrides = {"simulation": {"backend": args.backend}, "scenario": {}, "traffic": {}}
    if args.backend == "sumo":
        overrides["simulation"]["isolation"] = args.isolation
    if args.time_limit is not None:
        overrides["scenario"]["time_limit"] = args.time_limit
    if args.warmup is not None:
        overrides["traffic"]["warmup"] = args.warmup
    report = Report()
    before = report.add("before make")
    env = gym.make("UnsignalisedIntersection-v0", config=overrides)
    rng = np.random.default_rng(args.seed)
    steps, outcomes = 0, {"success": 0, "collision": 0, "timeout": 0}
    report.add("after make", worker=worker_pid(env))
    for episode in range(1, args.episodes + 1):
        env.reset(seed=args.seed + episode)
        while True:
            _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            steps += 1
            if terminated or truncated:
                outcomes[info["episode_summary"]["outcome"]] += 1
                break
        if episode % args.report_every == 0 or episode == args.episodes:
            report.add(f"episode {episode}", episode, steps, worker=worker_pid(env))
    pid = worker_pid(env)
    env.close()
    env.close()  # twice is safe
    time.sleep(0.2)
    after = report.add("after close", args.episodes, steps)
    warm = next((r for r in report.rows if r["episodes"] >= args.report_every), report.rows[-1])
    growth = report.rows[-1]["rss"] - warm["rss"]
    print(f"\noutcomes: {outcomes}; {steps / max(args.episodes, 1):.1f} steps per episode; "
          f"{steps / (after['wall'] - before['wall']):.0f} steps/s incl. resets")
    return verdict(before, after, growth, args.max_growth_mib, pid)


def churn(count: int) -> bool:
    import gymnasium as gym

    import intersection_gym  # noqa: F401

    report = Report()
    before = report.add("before churn")
    ok = True
    for isolation in ("in_process", "subprocess"):
        pids = []
        for i in range(count):
            env = gym.make("UnsignalisedIntersection-v0", isolation=isolation)
            env.reset(seed=i)
            env.step(1)
            pids.append(worker_pid(env))
            env.close()
            env.close()
        report.add(f"{count} x {isolation}", count)
        alive = [p for p in pids if p and Path(f"/proc/{p}").exists()]
        if alive:
            print(f"LEAK: worker processes still alive: {alive}")
            ok = False
    return verdict(before, report.rows[-1], report.rows[-1]["rss"] - report.rows[1]["rss"], None, None) and ok


def verdict(before: dict, after: dict, growth: float, max_growth: float | None, pid: int | None) -> bool:
    ok = True
    for key, name in (("children", "child processes"), ("fds", "open file descriptors"), ("temp", "temp entries")):
        if after[key] > before[key]:
            print(f"LEAK: {name}: {before[key]} before, {after[key]} after close")
            ok = False
    if pid is not None and Path(f"/proc/{pid}").exists():
        print(f"LEAK: worker process {pid} still exists after close")
        ok = False
    if max_growth is not None and growth > max_growth:
        print(f"LEAK?: resident memory grew {growth:.1f} MiB after warm-up (limit {max_growth} MiB)")
        ok = False
    print(f"RSS growth after warm-up: {growth:+.1f} MiB; children {before['children']} -> {after['children']}; "
          f"fds {before['fds']} -> {after['fds']}; temp entries {before['temp']} -> {after['temp']}")
    print("PASS" if ok else "FAIL")
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--backend", choices=("sumo", "highway"), default="sumo")
    parser.add_argument("--isolation", choices=("auto", "in_process", "subprocess"), default="in_process",
                        help="SUMO only (default in_process)")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--report-every", type=int, default=1000)
    parser.add_argument("--time-limit", type=float, default=None, help="scenario.time_limit (s); default the env's")
    parser.add_argument("--warmup", type=float, default=None, help="traffic.warmup (s); default the env's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-growth-mib", type=float, default=50.0)
    parser.add_argument("--churn", type=int, default=0, help="only create/close this many envs of each isolation")
    args = parser.parse_args(argv)
    private = tempfile.mkdtemp(prefix="soak_tmp_")
    os.environ["TMPDIR"] = tempfile.tempdir = private  # this process and its workers (spawned: they read TMPDIR)
    # multiprocessing's resource tracker: one helper process (and a pipe) per process, started by the first spawned
    # worker and kept until exit. Started here, before the baseline, so that it is not counted as a leak.
    resource_tracker.ensure_running()
    print(f"{datetime.date.today()} {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}; {' '.join(sys.argv)}")
    try:
        ok = churn(args.churn) if args.churn else soak(args)
    finally:
        leftovers = os.listdir(private)
        if leftovers:
            print(f"left in TMPDIR: {leftovers[:5]}{' ...' if len(leftovers) > 5 else ''}")
        for entry in Path(private).glob("**/*"):
            if entry.is_file():
                entry.unlink()
        for entry in sorted(Path(private).glob("**/*"), reverse=True):
            entry.rmdir()
        os.rmdir(private)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
