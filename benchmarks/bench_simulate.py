"""Forward-simulation speed of the virtual arm (va6 and va15, all afferents on).

    python benchmarks/bench_simulate.py              # va6 and va15, every path
    python benchmarks/bench_simulate.py --config va6
    python benchmarks/bench_simulate.py --methods    # also the Rosenbrock methods compared (va6)
    valgrind --tool=callgrind --instr-atstart=no python benchmarks/bench_simulate.py \
        --config va15 --callgrind constant            # instruction counts of one default call

For each configuration, 2 s from a settled state (alpha 0.3, gamma 0.3, output every 5 ms,
rtol = atol = 1e-6), with constant inputs and with three input pieces (at 0, 0.5 and 1.2 s),
on four paths:

- ``graph + CVODES``: ``simulate(..., method="cvodes")``, CVODES on CasADi's SX virtual machine;
- ``compiled ODE + CVODES``: ``simulate(..., method="cvodes", compiled=True)``;
- ``default (Rosenbrock C)``: ``simulate(...)``, the generated adaptive integrator (armocp.rosenbrock);
- ``fixed 1 ms ROS2 (C)``: the export's fixed-step ROS2 loop (armocp.export), 2 x 1000 steps, the C
  loop called through ctypes.

Printed per path: wall time of the simulate call (median of 3, after a warm-up call that
builds or loads everything), its CPU time (process time; on a shared machine the wall time
also counts other processes), the real-time factor, steps (accepted; rejected), f
evaluations, time per step, and the largest joint-angle and afferent differences to CVODES
at rtol 1e-10.  With va6, also the closed-loop arm (:mod:`armocp.spinal`, presets
stretch_reflex and full) against the open one on the default path.  Prints numbers; asserts
nothing.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import time

import casadi as ca
import numpy as np

from armocp import export, rosenbrock
from armocp.arm import VirtualArm
from armocp.simulation import simulate

DEG = np.pi / 180
T_END = 2.0
DT = 0.005


def timed(fn, repeat=3):
    """(result, median wall s, median CPU s) of fn() over ``repeat`` calls after a warm-up."""
    fn()
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        cpus.append(time.process_time() - c)
        walls.append(time.perf_counter() - w)
    return out, statistics.median(walls), statistics.median(cpus)


def afferent_columns(arm):
    return [arm.y_names.index(f"{m}.{s}") for m in arm.muscles for s in ("Ia", "II", "Ib")]


def errors(arm, x, y, ref):
    n = min(len(x), len(ref.x))
    dq = np.abs(x[:n, :arm.nq] - ref.x[:n, :arm.nq]).max()
    da = np.abs(y[:n][:, afferent_columns(arm)] - ref.y[:n][:, afferent_columns(arm)]).max()
    return dq, da


class _CFunction:
    """A CasADi-generated C function called through ctypes with numpy buffers (dense
    inputs and outputs in CasADi's column-major order): the call costs what the C costs,
    without the conversion of CasADi's Python interface (for the 153 x 1000 states of the
    fixed-step loop about as much as the 1000 steps themselves)."""

    def __init__(self, library, name):
        lib = ctypes.CDLL(str(library))
        self._lib, self._fn = lib, getattr(lib, name)
        self._fn.restype = ctypes.c_int
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, name + "_work")(*map(ctypes.byref, sizes))
        n_arg, n_res, n_iw, n_w = (max(1, s.value) for s in sizes)
        self._arg = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        self._iw = np.zeros(n_iw, np.int64)
        self._w = np.zeros(n_w)

    def __call__(self, inputs, outputs):
        for k, a in enumerate(inputs):
            self._arg[k] = a.ctypes.data
        for k, a in enumerate(outputs):
            self._res[k] = a.ctypes.data
        if self._fn(self._arg, self._res, self._iw.ctypes.data_as(ctypes.c_void_p),
                    self._w.ctypes.data_as(ctypes.c_void_p), 0):
            raise RuntimeError("the compiled function failed")


def fixed_step_run(arm):
    """The export's 1000-step ROS2 loop compiled (cached) and a function running 2 s of it
    (two calls of the C loop through ctypes); the states every 5 ms."""
    fn = export.symbolic_functions(arm, functions=["steps"])["steps"]
    cg = ca.CodeGenerator(fn.name() + ".c")
    cg.add(fn)
    library = export.cached_c_library({fn.name(): cg.dump()}, fn.name() + "_bench")
    steps = _CFunction(library, fn.name())
    n = export.n_steps_per_second()
    every = int(round(DT / export.STEP_S))

    def run(x0, U):  # U: nu x 2000, column k acts on step k
        X = np.empty((arm.nx, 2 * n + 1), order="F")
        X[:, 0] = x0
        U = np.asfortranarray(U)
        for half in range(2):
            out = np.empty((arm.nx, n), order="F")
            steps([np.ascontiguousarray(X[:, half * n]), np.asfortranarray(U[:, half * n:(half + 1) * n])], [out])
            X[:, half * n + 1:(half + 1) * n + 1] = out
        return X[:, ::every].T
    return run


def report(name, wall, cpu, n_steps, n_rej, n_f, dq, da):
    per = cpu / max(1, n_steps + (n_rej or 0)) * 1e6
    rej = f"; {n_rej}" if n_rej is not None else ""
    print(f"  {name:<26s} {wall * 1e3:8.1f} ms wall {cpu * 1e3:8.1f} ms CPU  "
          f"{T_END / wall:6.1f}x ({T_END / cpu:6.1f}x CPU)"
          f"  steps {n_steps:5d}{rej:<6s} f evals {n_f:6d}  {per:6.1f} us/step (CPU)  |dq| {dq:.1e} rad  "
          f"|d aff| {da:.2f} pps")


def run_config(config):
    q0 = {"va6": [60 * DEG, 80 * DEG], "va15": [60 * DEG, 80 * DEG, 0.0]}[config]
    t = time.perf_counter()
    arm = VirtualArm(config)
    build = time.perf_counter() - t
    x0 = arm.steady_state(np.array(q0), 0.3, 0.3, 0.3)
    nm = len(arm.muscles)
    pieces = [(0.0, arm.inputs(0.3, 0.3, 0.3)), (0.5, arm.inputs([0.5] * (nm // 2) + [0.1] * (nm - nm // 2), 0.3, 0.3)),
              (1.2, arm.inputs(0.2, 0.3, 0.3))]
    t = time.perf_counter()
    rosenbrock.stepper(arm)
    st_build = time.perf_counter() - t
    t = time.perf_counter()
    fixed = fixed_step_run(arm)
    fx_build = time.perf_counter() - t
    print(f"\n== {config}: {arm.nx} states, {arm.nu} inputs; arm built in {build:.1f} s, Rosenbrock stepper "
          f"{st_build:.1f} s, fixed-step loop {fx_build:.1f} s (first time: compile, then the cache); "
          f"load average {os.getloadavg()[0]:.2f}")
    grid = np.linspace(0.0, T_END, int(round(T_END / DT)) + 1)
    for label, u in (("constant inputs", pieces[0][1]), ("three input pieces (0, 0.5, 1.2 s)", pieces)):
        ref = simulate(arm, T_END, u, x0, dt=DT, rtol=1e-10, atol=1e-12, method="cvodes", compiled=True)
        print(f" {label}, 2 s, rtol = atol = 1e-6:")
        for name, kwargs in (("graph + CVODES", {"method": "cvodes"}),
                             ("compiled ODE + CVODES", {"method": "cvodes", "compiled": True}),
                             ("default (Rosenbrock C)", {})):
            res, wall, cpu = timed(lambda kw=kwargs: simulate(arm, T_END, u, x0, dt=DT, **kw))
            dq, da = errors(arm, res.x, res.y, ref)
            report(name, wall, cpu, res.stats["n_steps"], res.stats.get("n_rejected"), res.stats["n_fevals"], dq, da)
            if not kwargs:
                st = res.stats
                print(f"  {'':26s} (default: {res.settings['integrator'].split(':')[0]}; {st['n_jevals']} Jacobians, "
                      f"{st['n_lu']} factorisations, {st['n_solves']} solves; integration alone "
                      f"{st['wall_time_s'] * 1e3:.1f} ms wall)")
        U = np.column_stack([pieces[0][1] if not isinstance(u, list) else
                             [v for s, v in u if s <= k * export.STEP_S + 1e-12][-1] for k in range(2000)])
        X, wall, cpu = timed(lambda: fixed(x0, U))
        Y = np.asarray(arm.h.map(len(X))(X.T, np.asarray([U[:, min(int(round(tt / export.STEP_S)), 1999)]
                                                           for tt in grid]).T)).T
        dq, da = errors(arm, X, Y, ref)
        report("fixed 1 ms ROS2 (C)", wall, cpu, 2000, None, 4000, dq, da)


def compare_methods(config="va6"):
    """Every method of armocp.rosenbrock on three va6 cases (rtol = atol = 1e-6, 2 s)."""
    arm = VirtualArm(config)
    st = rosenbrock.stepper(arm)
    q0 = np.array([60 * DEG, 80 * DEG])
    xp = arm.steady_state(np.array([40 * DEG, 60 * DEG]))
    xp[arm.index("shoulder.qdot")], xp[arm.index("elbow.qdot")] = 1.0, -1.5
    cases = {"alpha 0.3 (bench)": (arm.steady_state(q0, 0.3, 0.3, 0.3), arm.inputs(0.3, 0.3, 0.3)),
             "passive, pushed": (xp, arm.inputs(0.0, 0.0, 0.0)),
             "full drive": (arm.steady_state(q0, 1.0, 1.0, 1.0), arm.inputs(1.0, 1.0, 1.0))}
    grid = np.linspace(0.0, T_END, int(round(T_END / DT)) + 1)
    print(f"\n== Rosenbrock methods on {config}, 2 s, output every {DT * 1e3:g} ms, rtol = atol = 1e-6 "
          "(methods without a continuous extension end a step at every output)")
    for case, (x0, u) in cases.items():
        ref = simulate(arm, T_END, u, x0, dt=DT, rtol=1e-10, atol=1e-12, method="cvodes", compiled=True)
        print(f" {case}:")
        for m, tb in rosenbrock.METHODS.items():
            res, wall, cpu = timed(lambda m=m: st.integrate(x0, u, grid, method=m))
            Y = st.outputs(res.x, np.tile(u, (len(res.x), 1)))
            dq, da = errors(arm, res.x, Y, ref)
            s = res.stats
            print(f"  {tb.name:<7s} ({tb.stages} stages, {1 + tb.f_evaluations} f per step"
                  f"{', dense output' if tb.dense else ''}): {cpu * 1e3:6.1f} ms CPU  steps {s['n_steps']:5d}; "
                  f"{s['n_rejected']:4d} rejected  f evals {s['n_fevals']:5d}  "
                  f"{cpu / (s['n_steps'] + s['n_rejected']) * 1e6:5.1f} us/step  |dq| {dq:.1e}  |d aff| {da:.3f}")


def instruction_count_run(config, pieces):
    """One warm default simulate call of the bench's set-up with callgrind's collection on
    around it only (run the script under ``valgrind --tool=callgrind --instr-atstart=no``):
    instruction counts that do not depend on the machine's load."""
    arm = VirtualArm(config)
    q0 = {"va6": [60 * DEG, 80 * DEG], "va15": [60 * DEG, 80 * DEG, 0.0]}[config]
    x0 = arm.steady_state(np.array(q0), 0.3, 0.3, 0.3)
    nm = len(arm.muscles)
    u = arm.inputs(0.3, 0.3, 0.3)
    if pieces:
        u = [(0.0, u), (0.5, arm.inputs([0.5] * (nm // 2) + [0.1] * (nm - nm // 2), 0.3, 0.3)),
             (1.2, arm.inputs(0.2, 0.3, 0.3))]
    simulate(arm, T_END, u, x0, dt=DT)
    toggle = ["callgrind_control", "-i"]
    subprocess.run([*toggle, "on", str(os.getpid())], check=True, capture_output=True)
    res = simulate(arm, T_END, u, x0, dt=DT)
    subprocess.run([*toggle, "off", str(os.getpid())], check=True, capture_output=True)
    print(f"{config}, {'three input pieces' if pieces else 'constant inputs'}: {res.stats}")


# ------------------------------------------------------------------ closed loop (armocp.spinal)
def closed_loop_cost(presets=("stretch_reflex", "full"), repeat=3):
    """The va6 run above (2 s, constant alpha 0.3, gamma 0.3, rtol = atol = 1e-6, output every
    5 ms, default Rosenbrock path) with the spinal circuits closed: each closed loop starts in
    the open arm's settled state with the same excitations 0.3 (descending drives from
    ``ClosedLoopArm.descending_for``), so only the feedback differs.  Prints per preset the
    states integrated, CPU time (median of ``repeat`` after a warm-up), step attempts (accepted +
    rejected), f evaluations, CPU per attempt, and the ratios to the open arm; the target is
    CPU (or wall) time <= 2x the open arm's.  The default path runs the delays exactly (read
    from the run's history); for comparison, each loop's ODE with its Padé delay lines on the
    same driver (``Padé lines``), as one driver call: without simulate's own work (about 3 ms),
    which the other rows include."""
    import os

    from armocp.rosenbrock import Session, stepper
    from armocp.spinal import ClosedLoopArm

    arm = VirtualArm("va6")
    q0 = np.array([60 * DEG, 80 * DEG])
    print(f"\n== closed-loop va6 (default Rosenbrock path, 2 s, rtol = atol = 1e-6; load average "
          f"{os.getloadavg()[0]:.1f})")
    base = None
    for preset in ("open", *presets):
        closed = ClosedLoopArm(arm, preset)
        d, x0 = closed.descending_for(q0, np.full(len(arm.muscles), 0.3), 0.3, 0.3)
        u = closed.inputs(d, 0.3, 0.3)
        simulate(closed, T_END, u, x0, dt=DT)  # warm-up: builds or loads the compiled integrator
        cpus, walls = [], []
        for _ in range(repeat):
            w, c = time.perf_counter(), time.process_time()
            res = simulate(closed, T_END, u, x0, dt=DT)
            cpus.append(time.process_time() - c)
            walls.append(time.perf_counter() - w)
        rows = [(preset, res.x.shape[1], statistics.median(cpus), statistics.median(walls), res.stats)]
        if not closed.is_open:  # the ODE with its delay lines on the same driver, one call
            grid = np.linspace(0.0, T_END, int(round(T_END / DT)) + 1)
            pade = Session(stepper(closed), rtol=1e-6, atol=1e-6, max_steps=100000)
            pade.run(x0, u, grid)
            cpus, walls = [], []
            for _ in range(repeat):
                pade = Session(stepper(closed), rtol=1e-6, atol=1e-6, max_steps=100000)
                w, c = time.perf_counter(), time.process_time()
                pade.run(x0, u, grid)
                cpus.append(time.process_time() - c)
                walls.append(time.perf_counter() - w)
            rows.append((f"{preset}, Padé lines", closed.nx, statistics.median(cpus), statistics.median(walls),
                         pade.stats))
        for label, nx, cpu, wall, s in rows:
            attempts = s["n_steps"] + s["n_rejected"]
            row = {"cpu": cpu, "attempts": attempts, "f": s["n_fevals"], "per": cpu / attempts}
            base = base or row
            print(f"  {label:27s} {nx:4d} states  {cpu * 1e3:7.1f} ms CPU ({wall * 1e3:7.1f} ms wall)  "
                  f"steps {s['n_steps']:4d}; {s['n_rejected']:3d} rejected  f evals {s['n_fevals']:5d}  "
                  f"{row['per'] * 1e6:5.1f} us/attempt (CPU)  x open: time {cpu / base['cpu']:.2f}, attempts "
                  f"{attempts / base['attempts']:.2f}, cost per attempt {row['per'] / base['per']:.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", action="append", choices=["va6", "va15"], help="configuration(s) (default both)")
    parser.add_argument("--methods", action="store_true", help="also compare the Rosenbrock methods (va6)")
    parser.add_argument("--callgrind", choices=["constant", "pieces"],
                        help="only one default simulate call, for callgrind (instruction_count_run)")
    args = parser.parse_args()
    if args.callgrind:
        return instruction_count_run((args.config or ["va6"])[0], args.callgrind == "pieces")
    configs = args.config or ["va6", "va15"]
    for config in configs:
        run_config(config)
    if "va6" in configs:
        closed_loop_cost()
    if args.methods:
        compare_methods()


if __name__ == "__main__":
    main()

