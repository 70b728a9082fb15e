"""Sweep engine overhead and scaling: the same short simulations as a plain loop and on Dask.

    python benchmarks/bench_sweep.py [--cases 200] [--t-end 0.1 [0.5 ...]] [--workers N] [--repeat 3]

The cases are a grid over the Fig. 7 set-up (problems/fig7.toml): ``--cases`` values of
gamma and alpha scale, each a ``--t-end`` s simulation (the default integrator) with five
signals kept.

- loop: :func:`armocp.sweep.worker.execute` case after case in this process, nothing
  written;
- Dask, 1 worker and ``--workers`` (default: every core): :func:`armocp.sweep` on an
  embedded LocalCluster; the time includes reading and checking the file, scheduling, moving
  the results, writing every task's cases (JSON records, npz trajectories), the summary (Parquet) and
  the combined trajectories (netCDF), each phase also printed.  Cluster start-up is printed separately.

Each process (the loop's, every worker) is warmed up before the clock starts: the arm built
and one case run (the first case of a process imports and builds what the others reuse; it
costs about a hundred cases).

Printed: wall times, overhead per case against the loop ((T_1 - T_loop) / cases), relative
overhead, speed-up T_1 / T_N and scaling efficiency speed-up / N, and the machine's load
average before and after each run (other processes share the cores: a loaded machine
lowers the speed-up without any fault of the engine).  The overhead is split into the part
that grows with the cases (the cases phase against the loop) and the fixed part of a sweep
(plan; the summary and the combined trajectories at the end).  Because a loaded machine also
slows the cases themselves, the CPU time of every process per case is printed too: the
workers' (the cases and Dask's work beside them) and this one's, split by thread (the
sweep's own thread: submitting, receiving, writing; Dask's event loop: scheduler, client,
nannies), and from them the speed-up the cores allow: with c + w ms of CPU per case in the
workers and k in this process, N workers on N cores reach at most N (c + w) / (c + w + k)
against 1 worker (which has this process on another core).

The same cases can cost tens of per cent more CPU in one process than in another, and from
one run of a few seconds to the next: ``--repeat`` rounds (default 3) of the loop, 1 worker
and N workers run interleaved and the verdicts use their medians; each Dask run is also
measured against the cases' own CPU time in its workers (the cases phase against the summed
CPU of the cases it ran), which does not depend on which process happened to be fast.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def sweep_file(directory: Path, cases: int, t_end: float) -> Path:
    n_g = 20 if cases % 20 == 0 else cases
    n_a = cases // n_g
    gammas = ", ".join(f"{g:.6g}" for g in np.linspace(0.0, 1.0, n_g))
    scales = ", ".join(f"{a:.6g}" for a in np.linspace(0.5, 1.0, n_a))
    path = directory / "bench_sweep.toml"
    path.write_text(f"""kind = "sweep"
[base]
problem = "fig7.toml"
runner = "simulation"
[grid]
inputs.gamma = [{gammas}]
inputs.alpha_scale = [{scales}]
[fixed]
simulation.t_end = {t_end}
[output]
signals = ["elbow.q", "shoulder.q", "hand.x", "hand.z", "BS.F"]
""")
    return path


def warm_up(runner, case) -> float:
    """Build the case's arm and run the case once in this process (what each process pays once:
    the arm, imports, compiled code loaded); returns that case's CPU time (s)."""
    from armocp.sweep.worker import execute

    return execute(runner, case)["record"]["cpu_s"]


def process_cpu() -> float:
    """User + system CPU time of this process (s): on a worker, its task and Dask's threads."""
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def thread_cpu() -> dict:
    """CPU time (s) of each thread of this process, by name."""
    import threading

    import psutil

    names = {t.native_id: t.name for t in threading.enumerate()}
    return {names.get(th.id, f"thread {th.id}"): th.user_time + th.system_time for th in psutil.Process().threads()}


def run_one(t_end, n_cases, worker_counts, tmp, repeat=1):
    import armocp
    from armocp.sweep import connect, plan
    from armocp.sweep.worker import execute

    path = sweep_file(tmp, n_cases, t_end)
    p = plan(path)
    described = [c.describe(p) for c in p.cases]
    n = len(p.cases)
    per = 1000 / n
    print(f"\n== {n} cases of {t_end} s (Fig. 7 arm), {os.cpu_count()} cores; {load()}")
    t0 = time.perf_counter()
    warm = warm_up(p.runner, described[0])
    print(f"    warm-up of a process (arm built, first case run: imports, static muscle functions): "
          f"{time.perf_counter() - t0:.1f} s, its case {warm:.2f} s CPU")
    t_loops, verdict = [], []
    times, cases_phase, efficiency = ({w: [] for w in worker_counts} for _ in range(3))
    for rnd in range(repeat):
        if repeat > 1:
            print(f"-- round {rnd + 1} of {repeat}")
        t0 = time.perf_counter()
        loop = [execute(p.runner, c) for c in described]
        t_loop = time.perf_counter() - t0
        assert all(r["record"]["status"] == "ok" for r in loop)
        cpu_loop = sum(r["record"]["cpu_s"] for r in loop)
        print(f"loop            {t_loop:8.2f} s   {1000 * t_loop / n:7.1f} ms/case   CPU of a case {cpu_loop * per:.1f} ms"
              f"   ({load()})")
        t_loops.append(t_loop)
        for workers in worker_counts:
            t0 = time.perf_counter()
            client, cluster = connect(workers=workers)
            client.run(warm_up, p.runner, described[0])  # every worker, before the clock starts
            start_s = time.perf_counter() - t0
            workers_cpu = sum(client.run(process_cpu).values())
            threads0 = thread_cpu()
            t0, cpu0 = time.perf_counter(), time.process_time()
            out = tmp / f"out-{t_end}-{workers}-{rnd}"
            info = armocp.sweep(path, out, client=client, progress=False)
            t_sweep = time.perf_counter() - t0
            here_cpu = time.process_time() - cpu0
            threads1 = thread_cpu()
            workers_cpu = sum(client.run(process_cpu).values()) - workers_cpu
            client.close()
            cluster.close()
            assert info["done"] == n, info
            summary = pd.read_parquet(out / "summary.parquet")
            cpu = float(summary["cpu_s"].sum())
            ph, pc = info["times_s"], info["cpu_s"]
            cases_phase[workers].append(ph["cases"])
            fixed = ph["plan"] + ph["results"]
            times[workers].append(t_sweep)
            over = t_sweep - t_loop
            print(f"Dask {workers} worker{'s' if workers > 1 else ' '}  {t_sweep:8.2f} s   "
                  f"{1000 * t_sweep / n:7.1f} ms/case   overhead {over * per:+6.1f} ms/case "
                  f"({100 * over / t_loop:+5.1f} %)   [cluster start + warm-up {start_s:.1f} s]   ({load()})")
            print(f"    of which per case (cases phase {ph['cases']:.2f} s against the loop): "
                  f"{(ph['cases'] - t_loop) * per:+.2f} ms/case ({100 * (ph['cases'] / t_loop - 1):+.1f} %); fixed: plan "
                  f"{ph['plan']:.3f} s + summary and combined trajectories {ph['results']:.3f} s = {fixed:.2f} s "
                  f"({100 * fixed / t_loop:.1f} % of this loop)")
            main = threads1.get("MainThread", 0.0) - threads0.get("MainThread", 0.0)
            loop_thread = sum(v - threads0.get(k, 0.0) for k, v in threads1.items() if k.startswith("IO loop"))
            others = here_cpu - main - loop_thread
            k = here_cpu * per
            w = (workers_cpu - cpu) * per
            c = cpu * per
            print(f"    CPU per case: workers {workers_cpu * per:.2f} ms = the cases {c:.2f} (loop {cpu_loop * per:.2f}) + "
                  f"Dask's worker side {w:.2f}; this process {k:.2f} ms = the sweep's thread {main * per:.2f} "
                  f"(plan {pc['plan'] * per:.2f}, cases {pc['cases'] * per:.2f}, results {pc['results'] * per:.2f}) + "
                  f"Dask's event loop (scheduler, client, nannies) {loop_thread * per:.2f} + other threads "
                  f"{others * per:.2f}; {summary['task'].nunique()} tasks")
            # the same cases can cost tens of per cent more CPU in one process than in another
            # (docs/performance.md); against the cases' own CPU time in the same workers, the
            # engine's share does not depend on which process happened to be fast
            eff = cpu / (workers * ph["cases"])
            efficiency[workers].append(eff)
            print(f"    against the cases' own CPU in these workers: cases phase {ph['cases']:.2f} s for "
                  f"{cpu:.2f} s of cases on {workers} worker{'s' if workers > 1 else ''}: efficiency {100 * eff:.1f} %"
                  + (f" (overhead per case {100 * (1 / eff - 1):+.1f} %)" if workers == 1 else
                     f" ({workers * eff:.2f}x a worker running the cases back to back)"))
            if workers > 1:
                print(f"    the cores allow at most {workers * (c + w) / (c + w + k):.2f}x against 1 worker "
                      f"({workers} (c + w) / (c + w + k), c + w = {c + w:.2f}, k = {k:.2f} ms per case)")
    med = float(np.median(t_loops))
    times = {w: float(np.median(v)) for w, v in times.items()}
    cases_phase = {w: float(np.median(v)) for w, v in cases_phase.items()}
    if repeat > 1:
        print(f"  medians of {repeat} rounds: loop {med:.2f} s, "
              + ", ".join(f"{w} worker{'s' if w > 1 else ''} {t:.2f} s" for w, t in times.items()))
    t_loop = med
    if 1 in times:
        rel = times[1] / t_loop - 1
        verdict.append(f"overhead at 1 worker {100 * rel:+.1f} % (per case {100 * (cases_phase[1] / t_loop - 1):+.1f} %): "
                       f"target <= 5 % {'holds' if rel <= 0.05 else 'missed'}")
    for workers in worker_counts:
        if workers > 1 and 1 in times:
            sp = times[1] / times[workers]
            verdict.append(f"{workers} workers / 1 worker {sp:.2f}x (cases phase "
                           f"{cases_phase[1] / cases_phase[workers]:.2f}x), efficiency {100 * sp / workers:.0f} %, "
                           f"against the loop {t_loop / times[workers]:.2f}x"
                           + (f": target >= 1.8x {'holds' if sp >= 1.8 else 'missed'}" if workers == 2 else ""))
    effs = {w: float(np.median(v)) for w, v in efficiency.items()}
    if 1 in effs:
        verdict.append(f"against the cases' own CPU (median): overhead per case at 1 worker {100 * (1 / effs[1] - 1):+.1f} %"
                       + "".join(f", {w} workers {w * e:.2f}x" for w, e in effs.items() if w > 1))
    for line in verdict:
        print("  " + line)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--t-end", type=float, nargs="+", default=[0.1],
                    help="simulated time per case (s); several values: one run each")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds of loop, 1 worker and N workers, interleaved; the verdicts use their medians "
                         "(a case's CPU time varies between processes and between runs of a few seconds)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="armocp-bench-sweep-"))
    for t_end in args.t_end:
        run_one(t_end, args.cases, sorted({1, args.workers}), tmp, args.repeat)
    print("\ntargets: overhead <= 5 % per case at 1 worker; >= 1.8x at 2 workers on 2 cores "
          "(wall times: meaningful on an idle machine only; the CPU lines hold at any load)")


if __name__ == "__main__":
    main()
