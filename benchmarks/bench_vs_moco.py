"""armocp's optimal control against OpenSim Moco on the same arm and tasks, in one run.

    python benchmarks/bench_vs_moco.py [--meshes 25,50,100] [--tasks hold,reach]
                                       [--solvers ipopt,fatrop] [--no-moco] [--moco-tol 1e-8]
                                       [--one-thread]

Tasks (va6, the arm supported in the horizontal plane):

- hold: the static posture at (shoulder 45 deg, elbow 90 deg) (joint-stiffness floor 2 N m/rad),
  pushed 2 deg off (dq = (+2, -2) deg) at rest, back at the posture and at rest after 0.5 s,
  least squared deviation of the drives from the static pattern;
- reach: from that posture, settled, to (75 deg, 60 deg) at rest in 0.5 s, least effort
  (integral of the summed squared drives).

armocp: :func:`armocp.collocation.hold_problem` / :func:`~armocp.collocation.reach_problem`
with their defaults (Radau IIA degree 2, staged from 10 intervals, derivatives compiled), with
each NLP solver of ``--solvers``.  Moco 4.6: MocoCasADiSolver with IPOPT (tolerance
``--moco-tol``), Hermite-Simpson collocation with the same number of mesh intervals, on the
``.osim`` export of the same arm (:func:`armocp.osim.to_osim`), run in a separate process
(``benchmarks/moco_worker.py``: the opensim wheel's bundled CasADi cannot share a process with
armocp's); skipped with a message when ``opensim`` cannot be imported.

How comparable the two problems are: the skeleton (masses, inertias, joint axes and ranges)
and the muscle paths are the same (the export's paths agree with armocp's to 1 mm within half a
wrap turn).  The muscles are not: the export writes Millard2012EquilibriumMuscle with the
Virtual Muscle's F0, optimal fascicle length, tendon slack length and a PCSA-weighted maximum
shortening velocity, and Moco's CasADi solver needs differentiable muscles, so the worker
replaces them by DeGrooteFregly2016Muscle with rigid tendons: Moco's problem has 2 + 2 + 6 = 10
states per point (coordinates, speeds, activations), armocp's 105 (joints; per muscle the
Virtual Muscle's slow and fast fibre-type activation filters, fascicle length and velocity
with fascicle mass, compliant tendon).  The tasks, durations, end conditions and meshes are the
same; the optima are not comparable numbers (different muscle models, objectives over
different drives), so only times and iterations are compared.  Moco's initial guess is its
default (the bounds' midpoints, the initial and final values interpolated); armocp's is its
recipes' (the arm simulated under a static pattern).

Printed per task and mesh: iterations (all stages for armocp), the solver's wall time, the
process CPU time (armocp: the whole recipe, NLP builds and simulated guesses included; Moco:
``study.solve()`` in its process) and the ratios Moco / armocp, with ``os.getloadavg()``.  On
a loaded machine read the CPU times and iterations (wall times are inflated by the other jobs;
CPU time also changes when the linear algebra's threads share the cores).  By default each
solver uses the threads it would use for a user (Moco evaluates its model in parallel threads,
both solvers' MUMPS runs on OpenBLAS's threads); with ``--one-thread`` both run on one thread
(Moco's ``parallel`` 0, ``OPENBLAS_NUM_THREADS=1`` for armocp's and the worker's MUMPS), the
comparison on the same resources.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from armocp import collocation, ocp
from armocp.arm import VirtualArm
from armocp.errors import SolverError
from armocp.osim import to_osim

WORKER = Path(__file__).with_name("moco_worker.py")
START_DEG, END_DEG, DQ_DEG, T = (45.0, 90.0), (75.0, 60.0), (2.0, -2.0), 0.5


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def opensim_available() -> str | None:
    """None if ``opensim`` imports in a separate process, else why not."""
    out = subprocess.run([sys.executable, "-c", "import opensim"], capture_output=True, text=True)
    return None if out.returncode == 0 else (out.stderr.strip().splitlines() or ["import failed"])[-1]


def moco(model, task, N, start, end, tol, parallel=None):
    """Solve one task in Moco in a separate process; returns the worker's result dict."""
    q0 = np.asarray(start.q, float) + (np.radians(DQ_DEG) if task == "hold" else 0.0)
    qf = np.asarray(start.q if task == "hold" else end.q, float)
    arm = start.arm
    req = {"model": str(model), "task": task, "T": T, "N": N, "tol": tol,
           "q0": dict(zip(arm.joints, q0.tolist())), "qf": dict(zip(arm.joints, qf.tolist())),
           "activation0": dict(zip(arm.muscles, np.clip(start.alpha, 0, 1).tolist())),
           "reference": dict(zip(arm.muscles, np.clip(start.alpha, 0, 1).tolist()))}
    if parallel is not None:
        req["parallel"] = parallel
    with tempfile.TemporaryDirectory() as tmp:
        rq, rs = Path(tmp) / "request.json", Path(tmp) / "result.json"
        rq.write_text(json.dumps(req))
        # in its own directory (OpenSim writes opensim.log there), no stdin
        out = subprocess.run([sys.executable, str(WORKER), str(rq), str(rs)], capture_output=True, text=True,
                             cwd=tmp, stdin=subprocess.DEVNULL)
        if out.returncode != 0:
            return {"error": (out.stderr.strip().splitlines() or ["worker failed"])[-1]}
        return json.loads(rs.read_text())


def armocp_solve(task, N, start, end, solver):
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        if task == "hold":
            _, s = collocation.hold_problem(start, T=T, N=N, dq=tuple(np.radians(DQ_DEG)), solver=solver)
        else:
            _, s = collocation.reach_problem(start, end, T=T, N=N, solver=solver)
        status, ok = s.status, s.success
    except SolverError as exc:
        s, status, ok = exc.result, exc.result.status, False
    return {"status": status, "success": ok, "iterations": s.total_iterations, "solver_s": s.total_time_s,
            "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0, "objective": s.objective,
            "stages": [(st["N"], st["iterations"]) for st in s.stages],
            "hand_error_mm": 1000 * float(s.hand_error().max()) if ok else math.nan}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--meshes", default="25,50,100")
    ap.add_argument("--tasks", default="hold,reach")
    ap.add_argument("--solvers", default="ipopt", help="armocp's NLP solvers, e.g. ipopt,fatrop")
    ap.add_argument("--no-moco", action="store_true")
    ap.add_argument("--moco-tol", type=float, default=1e-8)
    ap.add_argument("--one-thread", action="store_true",
                    help="both solvers on one thread (Moco's parallel 0, OPENBLAS_NUM_THREADS=1 for both MUMPS)")
    args = ap.parse_args()
    if args.one_thread:
        # read by OpenBLAS when IPOPT's plugin loads (armocp's at its first solve below, the
        # worker's in its own process, which inherits the environment)
        os.environ["OPENBLAS_NUM_THREADS"] = "1"
        print("one thread each: Moco parallel 0, OPENBLAS_NUM_THREADS=1")
    print(f"{load()} at the start; {os.cpu_count()} cores")
    arm = VirtualArm("va6", smooth=collocation.SHARPNESS)
    start = ocp.solve_posture(arm, np.radians(START_DEG), stiffness=2.0)
    end = ocp.solve_posture(arm, np.radians(END_DEG), stiffness=2.0)
    why = "--no-moco" if args.no_moco else opensim_available()
    tmp = tempfile.TemporaryDirectory()
    model = to_osim(arm, Path(tmp.name) / "armocp_va6.osim")
    if why:
        print(f"Moco skipped: {why}")
    for N in [int(v) for v in args.meshes.split(",")]:
        for task in args.tasks.split(","):
            mo = None if why else moco(model, task, N, start, end, args.moco_tol, 0 if args.one_thread else None)
            if mo is not None:
                if "error" in mo:
                    print(f"{task} N={N} Moco failed: {mo['error']}")
                    mo = None
                else:
                    print(f"{task} N={N} Moco: {mo['status']}, {mo['iterations']} iterations, solver "
                          f"{mo['solver_duration_s']:.2f} s wall, CPU {mo['cpu_s']:.2f} s, objective "
                          f"{mo['objective']:.6g}, {mo['n_states']} states; load {mo['load']:.1f}")
            for solver in args.solvers.split(","):
                r = armocp_solve(task, N, start, end, solver)
                line = (f"{task} N={N} armocp/{solver}: {r['status']}, {r['iterations']} iterations {r['stages']}, "
                        f"solver {r['solver_s']:.2f} s wall, recipe CPU {r['cpu_s']:.2f} s (wall {r['wall_s']:.2f} s), "
                        f"objective {r['objective']:.6g}, re-simulated hand within {r['hand_error_mm']:.3f} mm; {load()}")
                if mo is not None:
                    line += (f"\n    Moco / armocp: CPU {mo['cpu_s'] / r['cpu_s']:.2f}x, solver wall "
                             f"{mo['solver_duration_s'] / r['solver_s']:.2f}x, iterations "
                             f"{mo['iterations'] / max(r['iterations'], 1):.2f}x")
                print(line, flush=True)
    tmp.cleanup()


if __name__ == "__main__":
    main()
