"""The closed-loop arm (armocp.spinal): simulation cost against the open arm, the Padé delay
approximation's error against exact delays, and the equilibria's eigenvalues per preset.

    python benchmarks/bench_spinal.py            # all three parts
    python benchmarks/bench_spinal.py --part simulate|cost|accuracy|delays|stability|deafferentation

- simulate: the bench_simulate set-up (va6, 2 s, constant drive 0.3, gamma 0.3, rtol 1e-6) on
  the default path (Rosenbrock in C, the delays exact) and on CVODES with the compiled ODE
  (the delays as Padé lines), for the open arm and the closed loops stretch_reflex and full
  (descending drive 0.3: the loops' own excitations).
- cost: where the closed loop's extra simulation time goes, on the default Rosenbrock path
  (the bench_simulate set-up, each loop started in the open arm's settled state with
  excitations 0.3): per variant of ``full`` (each pathway removed in turn) the states, step
  attempts (accepted + rejected), f evaluations and CPU time per attempt.  Step attempts are
  what load does not change; each variant compiles once.
- accuracy: the bench_simulate set-up (2 s) on the default path (the delays exact) against the
  loop with Padé lines of order 8 on CVODES at rtol = atol = 1e-10, for stretch_reflex and
  full: the driver's step attempts and CPU (one call over the 2 s, no simulate around it) and
  the largest differences of the joint angles, motoneuron excitations and Ia rates; variants:
  the Padé-line ODE on the same driver, the pools' tolerance unscaled, and rtol = atol of
  1e-6, 5e-7, 3e-7 (a work-precision comparison); the open arm against CVODES at 1e-10.
- delays: a 1.5 N m, 50 ms extending elbow pulse on the arm holding the README's posture
  (descending 0.2): the agonist's (BS) reflex excitation, Padé order 1..8 in the ODE (CVODES
  rtol 1e-8) against the exact delays of the 1 ms fixed-step run (ring buffers); peak rise and
  onset (5 % of the rise); and against the adaptive integrator's exact delays at rtol 1e-10
  (peak, and onset on a 0.1 ms grid, the Padé run's too).  Order 0 row: the same ODE
  comparison for an arm without any afferent pathway (the fixed-step discretisation error
  alone).
- stability: eigenvalues of the linearised closed loop at equilibria at the README's posture and
  the ladder's A, B, C, per preset: (1) descending drive 0.2 to every muscle, gamma 0.3, held
  by the external torque that balances it; (2) the least-effort open-loop posture
  (armocp.solve_posture) carried over as descending drives (ClosedLoopArm.descending_for).
- deafferentation: the arm holding the README's posture under three extending elbow pulses 1 s
  apart (armocp.reflex.deafferentation), deafferented, with phasic thresholds (full) and with
  thresholds counted from each muscle's resting rate (stretch_reflex_rest for offsets 0 to
  20 pps above rest, full_rest): the equilibrium's leading eigenvalue and the holding errors.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from armocp import reflex, spinal, spinal_fixed
from armocp.arm import VirtualArm
from armocp.simulation import simulate
from armocp.spinal import ClosedLoopArm

DEG = np.pi / 180


def bench_simulate():
    q0 = np.array([60 * DEG, 80 * DEG])
    arm = VirtualArm("va6")
    base = {}
    for preset in ("open", "stretch_reflex", "full"):
        t = time.perf_counter()
        closed = ClosedLoopArm(arm, preset)
        build = time.perf_counter() - t
        x0 = closed.steady_state(q0, 0.3, 0.3, 0.3)
        u = closed.inputs(0.3, 0.3, 0.3)
        for compiled in (False, True):
            simulate(closed, 0.05, u, x0, compiled=compiled)  # warm-up (and compile once)
            cpus = []
            for _ in range(3):
                t = time.process_time()
                res = simulate(closed, 2.0, u, x0, dt=0.005, compiled=compiled)
                cpus.append(time.process_time() - t)
            cpu = min(cpus)
            key = "CVODES, compiled ODE" if compiled else "default (Rosenbrock)"
            base.setdefault(key, cpu)
            print(f"va6 {preset:15s} {key:21s}: {res.x.shape[1]} states, build {build:.2f} s, 2 s simulation "
                  f"{cpu * 1e3:.1f} ms CPU ({res.stats['n_steps']} steps), {cpu / base[key]:.2f}x the open arm "
                  f"(load average {os.getloadavg()[0]:.1f})")


def bench_cost():
    arm = VirtualArm("va6")
    q0 = np.array([60 * DEG, 80 * DEG])
    variants = [("open", {}), ("stretch_reflex", {}), ("full", {})]
    variants += [("full", {p: {"gain": 0.0}}) for p in spinal.PATHWAYS]
    print("variant                          states  attempts (rejected)  f evals  CPU ms  us/attempt  attempts x open")
    base = None
    for preset, pathways in variants:
        closed = ClosedLoopArm(arm, preset, pathways=pathways)
        d, x0 = closed.descending_for(q0, np.full(len(arm.muscles), 0.3), 0.3, 0.3)
        u = closed.inputs(d, 0.3, 0.3)
        simulate(closed, 2.0, u, x0)  # warm-up: compile or load
        cpu = []
        for _ in range(3):
            c = time.process_time()
            res = simulate(closed, 2.0, u, x0, dt=0.005)
            cpu.append(time.process_time() - c)
        s = res.stats
        attempts = s["n_steps"] + s["n_rejected"]
        base = base or attempts
        label = preset + "".join(f" without {p}" for p in pathways)
        print(f"{label:32s} {res.x.shape[1]:6d}  {attempts:8d} ({s['n_rejected']:4d})  {s['n_fevals']:8d}  "
              f"{min(cpu) * 1e3:6.1f}  {min(cpu) / attempts * 1e6:10.1f}  {attempts / base:14.2f}", flush=True)


def bench_accuracy():
    from armocp import spinal_fixed
    from armocp.rosenbrock import Session, stepper

    arm = VirtualArm("va6")
    q0 = np.array([60 * DEG, 80 * DEG])
    grid = np.round(np.linspace(0.0, 2.0, 401), 12)

    def driver(st, x0, u, atol, tol, history=None):
        """One call over the 2 s: (session, CPU s of the best of 3, states)."""
        best = None
        for _ in range(3):
            s = Session(st, rtol=tol, atol=atol, max_steps=100000)
            if history is not None:
                s.start_history(history)
            c = time.process_time()
            r = s.run(x0, u, grid)
            cpu = time.process_time() - c
            best = cpu if best is None else min(best, cpu)
        return s, best, r.x

    def report(label, s, cpu, errors):
        attempts = s.stats["n_steps"] + s.stats["n_rejected"]
        print(f"{label:58s} attempts {attempts:5d} ({s.stats['n_rejected']:4d})  CPU {cpu * 1e3:6.1f} ms  "
              + "  ".join(f"{k} {v:.1e}" for k, v in errors.items()), flush=True)

    open_loop = ClosedLoopArm(arm)
    d, x0 = open_loop.descending_for(q0, np.full(len(arm.muscles), 0.3), 0.3, 0.3)
    u = np.asarray(open_loop.inputs(d, 0.3, 0.3), float)
    U = np.tile(u, (len(grid), 1))
    X_ref = reflex.integrate(open_loop, grid, U, x0, rtol=1e-10, atol=1e-10)
    s, cpu, X = driver(stepper(arm), np.asarray(x0, float), u, 1e-6, 1e-6)
    report("open, rtol = atol = 1e-6", s, cpu, {"q (rad)": np.max(np.abs(X[:, :2] - X_ref[:, :2]))})
    for preset in ("stretch_reflex", "full"):
        closed, ref = ClosedLoopArm(arm, preset), ClosedLoopArm(arm, preset, delay_order=8)
        d, x0 = closed.descending_for(q0, np.full(len(arm.muscles), 0.3), 0.3, 0.3)
        _, x0_ref = ref.descending_for(q0, np.full(len(arm.muscles), 0.3), 0.3, 0.3)
        u = np.asarray(closed.inputs(d, 0.3, 0.3), float)
        U = np.tile(u, (len(grid), 1))
        X_ref = reflex.integrate(ref, grid, U, x0_ref, rtol=1e-10, atol=1e-10)
        y_ref = dict(zip(ref.y_names, np.asarray(ref.h.map(len(grid))(X_ref.T, U.T))))

        def errors(s, X):
            y = dict(zip(closed.y_names, s.outputs(X, U).T))
            return {"q (rad)": max(np.max(np.abs(y[n] - y_ref[n])) for n in ("shoulder.q", "elbow.q")),
                    "mn": max(np.max(np.abs(y[f"{m}.mn"] - y_ref[f"{m}.mn"])) for m in closed.muscles),
                    "Ia (pps)": max(np.max(np.abs(y[f"{m}.Ia"] - y_ref[f"{m}.Ia"])) for m in closed.muscles)}

        s, cpu, X = driver(stepper(closed), np.asarray(x0, float), u, 1e-6, 1e-6)
        report(f"{preset}, Padé lines (order 4), 1e-6", s, cpu, errors(s, X))
        st = spinal_fixed.exact_stepper(closed)
        scale, hist = spinal_fixed.tolerance_scale(closed), spinal_fixed.initial_history(closed, x0, u)
        xs = np.asarray(x0, float)[:st.nx]
        for tol in (1e-6, 5e-7, 3e-7):
            for label, sc in (("pools' atol scaled (default)", scale), ("pools' atol unscaled", np.ones(st.nx))):
                if label.endswith("unscaled") and np.all(scale == 1.0):
                    continue  # no pools: the same run
                s, cpu, X = driver(st, xs, u, tol * sc, tol, hist)
                report(f"{preset}, exact, {label}, {tol:.0e}", s, cpu, errors(s, X))


def bench_delays():
    arm = VirtualArm("va6", smooth=20)
    t = np.round(np.arange(0, 0.2005, 0.001), 12)
    pulse = [(0.02, 0.05, -1.5)]
    # the exact delays of the adaptive integrator at rtol 1e-10: a reference without the fixed
    # step's sampling (onsets to the output grid's 0.1 ms)
    fine = np.round(np.arange(0, 0.2 + 1e-9, 1e-4), 12)
    closed = ClosedLoopArm(arm, "stretch_reflex", perturbation=True)
    x, u = reflex.posture(closed, reflex.POSTURE, 0.2, 0.3, 0.3)
    on = reflex.pulse_inputs(closed, u, np.array([pulse[0][0]]), pulse)[0]
    ad = simulate(closed, 0.2, [(0.0, u), (0.02, on), (0.07, u)], x, t_grid=fine, rtol=1e-10, atol=1e-10)
    ra_rise, ra_onset = ad["BS.u"].max() - ad["BS.u"][0], reflex.onset(fine, ad["BS.u"], 0.02)
    print(f"adaptive exact delays (rtol 1e-10, 0.1 ms grid): peak rise {ra_rise:.5f}, onset {ra_onset * 1e3:.2f} ms")
    print("order  states  peak rise exact  Padé   |err|  |err| vs adaptive   onset exact (ms)  Padé (ms)  |err| (ms)  "
          "|err| vs adaptive (ms)")
    for order in (0, 1, 2, 3, 4, 6, 8):
        closed = ClosedLoopArm(arm, "open" if order == 0 else "stretch_reflex", perturbation=True,
                               delay_order=order or spinal.PADE_ORDER)
        x, u = reflex.posture(closed, reflex.POSTURE, 0.2, 0.3, 0.3)
        U = reflex.pulse_inputs(closed, u, t, pulse)
        ex = spinal_fixed.run(closed, 0.2, lambda tt: U[int(round(tt / 1e-3))], x)
        ye = dict(zip(ex["y_names"], ex["y"].T))
        ya = reflex.response(closed, t, reflex.integrate(closed, t, U, x), U)
        sig = "BS.u" if order else "elbow.q"
        re, ra = ye[sig].max() - ye[sig][0], ya[sig].max() - ya[sig][0]
        if order == 0:
            err = np.max(np.abs(ye[sig] - ya[sig]))
            print(f"  -    {closed.nx:5d}  no reflex: elbow angle, fixed step vs CVODES max |diff| {err:.2e} rad")
            continue
        # the Padé run's onset on the fine grid too (CVODES, same ODE)
        Uf = reflex.pulse_inputs(closed, u, fine, pulse)
        of = reflex.onset(fine, reflex.response(closed, fine, reflex.integrate(closed, fine, Uf, x), Uf)[sig], 0.02)
        oe, oa = reflex.onset(t, ye[sig], 0.02), reflex.onset(t, ya[sig], 0.02)
        print(f"{order:5d}  {closed.nx:5d}  {re:14.5f}  {ra:8.5f} {abs(ra - re):.1e}  {abs(ra - ra_rise):13.1e}   "
              f"{oe * 1e3:14.2f}  {oa * 1e3:9.2f}  {abs(oa - oe) * 1e3:9.3f}  {abs(of - ra_onset) * 1e3:18.2f}")


def bench_stability():
    arm = VirtualArm("va6", smooth=20)
    postures = {"README (49, 75.5)": (49.0, 75.5), "A (75, 100)": (75.0, 100.0), "B (50, 70)": (50.0, 70.0),
                "C (20, 45)": (20.0, 45.0)}
    for preset in spinal.presets():
        for name, q in postures.items():
            rest = spinal.resting_rates(arm, np.radians(q), 0.2, 0.3, 0.3)
            closed = ClosedLoopArm(arm, preset, perturbation=True, rest_rates=rest)
            try:
                x, u = reflex.posture(closed, np.radians(q), 0.2, 0.3, 0.3)
            except Exception as exc:  # report, keep going
                print(f"{preset:15s} {name:18s}: no settled state ({exc})")
                continue
            _report(preset, name + " held", spinal.stability(closed, x, u))
    from armocp.ocp import solve_posture

    for name, q in postures.items():
        sol = solve_posture(arm, np.radians(q))
        rest = spinal.resting_rates(arm, np.radians(q), sol.alpha, 0.3, 0.3)
        for preset in spinal.presets():
            closed = ClosedLoopArm(arm, preset, rest_rates=rest)
            d, x = closed.descending_for(np.radians(q), sol.alpha, 0.3, 0.3)
            u = np.r_[d, np.full(2 * len(closed.muscles), 0.3)]
            _report(preset, name + " posture", spinal.stability(closed, x, u))


def bench_deafferentation():
    arm = VirtualArm("va6", smooth=20)
    q, g, ex = np.array(reflex.POSTURE), 0.3, 0.2
    rest = spinal.resting_rates(arm, q, ex, g, g)
    print(f"README posture, every muscle at excitation {ex}, gamma {g}; extending elbow pulses 1 N m, 50 ms, "
          f"1 s apart (errors in deg; settling: within 2 deg, inf: not within the 1 s window)")
    print("variant                               max Re at rest (1/s)  peak  overshoot  IAE/pulse (deg s)  "
          "settling (s)  train IAE (deg s)  CPU s")
    rows = [("deafferented", "deafferented", None), ("full (phasic thresholds)", "full", None)]
    rows += [(f"stretch_reflex_rest, offset {o:g} pps", "stretch_reflex_rest",
              {"Ia_exc": {"threshold": o}}) for o in (0.0, 3.0, 5.0, 8.0, 10.0, 15.0, 20.0)]
    rows += [("full_rest", "full_rest", None)]
    for label, preset, over in rows:
        c = time.process_time()
        closed = ClosedLoopArm(arm, preset, perturbation=True, rest_rates=rest, pathways=over)
        x, u = reflex.held_posture(closed, q, ex, g, g)
        max_re = spinal.stability(closed, x, u)["max_real"]
        r = reflex.deafferentation(arm, q=q, excitation=ex, gamma_stat=g, gamma_dyn=g, presets=(preset,),
                                   pathways={preset: over} if over else None)
        s = r["summary"][preset]
        print(f"{label:37s} {max_re:20.3f}  {np.degrees(s['peak_error_rad']):5.2f}  "
              f"{np.degrees(s['overshoot_rad']):9.2f}  {np.degrees(s['iae_rad_s']):17.2f}  {s['settling_s']:12.2f}  "
              f"{np.degrees(s['train_iae_rad_s']):17.2f}  {time.process_time() - c:5.1f}", flush=True)


def _report(preset, name, s):
    w = s["eigenvalues"][:2]
    flag = "UNSTABLE" if s["unstable"] else "stable"
    print(f"{preset:15s} {name:26s}: {flag:8s} max Re {s['max_real']:8.3f} /s, leading "
          + ", ".join(f"{z.real:.3f}{z.imag:+.3f}j" for z in w), flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["simulate", "cost", "accuracy", "delays", "stability", "deafferentation"])
    args = parser.parse_args()
    for part, fn in (("simulate", bench_simulate), ("cost", bench_cost), ("accuracy", bench_accuracy),
                     ("delays", bench_delays), ("stability", bench_stability),
                     ("deafferentation", bench_deafferentation)):
        if args.part in (None, part):
            print(f"--- {part}")
            fn()


if __name__ == "__main__":
    main()
