"""Evaluation time of Lmt(q) and R(q) = -dLmt/dq for the 15 muscles of va15.

Run from the repository root:  PYTHONPATH=. python benchmarks/bench_paths.py
Variants: the same expression built on MX (the skeleton's frame placements as one Function
call node) and that graph expanded to SX; the SX Functions as built (``paths.lmt``,
``paths.moment_arms``) and after ``expand()`` (a no-op for SX); one Function giving both; and
mapped over 1000 postures.  Times are per call from Python (casadi's virtual machine, no C code).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np


def bench(f, args, n=2000):
    f(*args)
    t = time.perf_counter()
    for _ in range(n):
        f(*args)
    return (time.perf_counter() - t) / n


def main():
    t0 = time.perf_counter()
    from armocp.paths import MusclePaths

    paths = MusclePaths.load("va15")
    t_build = time.perf_counter() - t0
    q = ca.DM([0.3, 1.2, -0.4])
    qs = ca.SX.sym("q", 3)
    L = paths.lmt_expr(qs)
    both = ca.Function("both", [qs], [L, -ca.jacobian(L, qs)])
    qm = ca.MX.sym("q", 3)  # the same expression on MX: the skeleton's fk stays one call node
    Lm = paths.lmt_expr(qm)
    lmt_mx = ca.Function("lmt_mx", [qm], [Lm])
    R_mx = ca.Function("R_mx", [qm], [-ca.jacobian(Lm, qm)])
    rows = [
        ("lmt (MX graph, fk as a call)", lmt_mx),
        ("lmt (MX graph) expanded to SX", lmt_mx.expand()),
        ("moment_arms (MX graph)", R_mx),
        ("moment_arms (MX graph) expanded", R_mx.expand()),
        ("lmt (SX Function)", paths.lmt),
        ("lmt expanded", paths.lmt.expand()),
        ("moment_arms (SX Function)", paths.moment_arms),
        ("moment_arms expanded", paths.moment_arms.expand()),
        ("lmt + moment_arms in one Function", both),
    ]
    print(f"build MusclePaths.load('va15') (skeleton + 15 paths + AD): {t_build:.2f} s")
    print(f"{'function':38s} {'nodes':>7s} {'time per call (us)':>20s}")
    for name, f in rows:
        nodes = f.n_nodes() if f.is_a("SXFunction") else -1
        print(f"{name:38s} {nodes:7d} {1e6 * bench(f, [q]):20.1f}")
    # batched: 1000 postures in one mapped call
    Q = ca.DM(np.random.default_rng(0).uniform([-0.7, 0, -1.5], [2.0, 2.2, 1.5], (1000, 3)).T)
    for name, f in (("lmt, map(1000)", paths.lmt.map(1000)), ("moment_arms, map(1000)", paths.moment_arms.map(1000))):
        print(f"{name:38s} {'':7s} {1e6 * bench(f, [Q], n=20) / 1000:20.2f}  (per posture)")


if __name__ == "__main__":
    main()
