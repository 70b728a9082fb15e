"""Stiffness at arrival: a reach whose hand must arrive with an end-point stiffness floor.

The reach A -> B of the README's postures (problems/stiffness_ladder.toml) in T s, least
effort (integral of sum alpha^2), the hand within ``hand_tolerance_m`` of B and at rest at T,
and d^T K_x d >= k at T along the movement's unit direction d (A's hand to B's), for k = 0
(the plain least-effort reach) and rising fractions of the capacity at B (the largest
d^T K_x d any static pattern holding B reaches; :func:`~armocp.studies.arm_checks.directional_capacity`).

Checked: every plan re-simulated by CVODES (the whole arm, spindles and GTOs included) stays
within ``resimulation_m`` of its hand path; the static stiffness at the re-simulated final
state (its joint angles and fascicle lengths, the last interval's drive) meets the floor
within ``floor_relative``; the effort rises with k.  Reported: effort, the alpha patterns
and when the antagonists co-contract, the ellipses at T, the hand's overshoot past B along
d, and the Ia and II of the agonists and antagonists through the movement.

Levels are solved from the stiffest down: the stiffest staged (``coarse`` intervals first,
then N) from the arm released towards B, its mesh then refined where the local error of its
plan is largest (``mesh_refinements`` passes of :func:`~armocp.ocp.recipes.refine_mesh`);
each less stiff level on that mesh from the stiffer plan re-simulated
(:meth:`~armocp.ocp.arm_problem.ArmProblem.guess_resimulated`), which meets the weaker floor
as well, so that IPOPT starts from a plan (nearly) feasible for it and descends from its
effort.  (Solved from the plain reach up, the less stiff levels' optima came out above the
stiffer ones' -- different local optima; measurements: docs/performance.md.)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from .. import schema
from ..errors import ModelFileError
from . import StudyHeader, write_arrays, write_summary
from .arm_checks import directional_capacity, hand_of, resimulate_cvodes, stage_record, state_stiffness

NAME = "stiffness_arrival"


class ArmTable(schema.Strict):
    config: Literal["va6"] = "va6"
    smooth: float = Field(20.0, gt=0)


class ReachTable(schema.Strict):
    start_q_deg: dict[str, float]
    start_stiffness: float = Field(4.0, ge=0)
    target_q_deg: dict[str, float]
    guess_stiffness: float = Field(4.0, ge=0)
    T: float = Field(0.8, gt=0)
    N: int = Field(50, ge=2)
    coarse: int | None = Field(10, ge=2)
    degree: int = Field(2, ge=1, le=9)      # of the collocation polynomials (Radau)
    mesh_refinements: int = Field(1, ge=0)  # passes of local-error refinement of the stiffest level's mesh
    hand_tolerance_m: float = Field(0.001, gt=0)


class LevelsTable(schema.Strict):
    fractions: list[float] = Field([0.0, 0.3, 0.55, 0.8], min_length=2)


class CheckTable(schema.Strict):
    resimulation_m: float = Field(0.001, gt=0)
    floor_relative: float = Field(0.02, ge=0, lt=1)


class StiffnessArrival(StudyHeader):
    study: Literal["stiffness_arrival"]
    arm: ArmTable = ArmTable()
    reach: ReachTable
    levels: LevelsTable = LevelsTable()
    check: CheckTable = CheckTable()


SCHEMA = StiffnessArrival


def check(spec, where: str) -> None:
    """The file's postures name the arm's joints; the fractions rise from 0 and stay below 1."""
    from ..problems import check_angles

    check_angles(spec.reach.start_q_deg, spec.arm.config, f"{where}: reach.start_q_deg")
    check_angles(spec.reach.target_q_deg, spec.arm.config, f"{where}: reach.target_q_deg")
    f = spec.levels.fractions
    if f[0] != 0.0 or any(b <= a for a, b in zip(f, f[1:])) or f[-1] >= 1.0:
        raise ModelFileError(f"{where}: levels.fractions = {f}: expected 0 first, then rising, below 1 "
                             "(fractions of the capacity at the target)")


def _goals(G, hand_target, tol, d, k):
    goals = [G.Effort(), G.HandAt(tuple(hand_target), tolerance=tol), G.AtRest()]
    if k > 0:
        goals.append(G.EndpointStiffness(direction=tuple(d), bounds=(k, None), name="arrival stiffness"))
    return goals


def solve_levels(spec, *, progress: bool = True) -> dict:
    """Every level's plan (module docstring): the arm, start, direction, capacity and per
    level the problem, solution and record of its solves."""
    from ..arm import VirtualArm
    from ..ocp import ArmProblem, K_MIN, StaticProblem, goals as G, solve_posture
    from ..ocp.recipes import REFINE_IPOPT, refine_mesh

    r = spec.reach
    arm = VirtualArm(spec.arm.config, smooth=spec.arm.smooth)
    qA = np.radians([r.start_q_deg[j] for j in arm.joints])
    qB = np.radians([r.target_q_deg[j] for j in arm.joints])
    start = solve_posture(arm, qA, stiffness=r.start_stiffness)
    pA, pB = hand_of(arm, qA), hand_of(arm, qB)
    d = (pB - pA) / np.linalg.norm(pB - pA)
    capacity, _, cap_record = directional_capacity(arm, qB, d, k_min=K_MIN)
    say = (lambda text: print(f"armocp study {NAME}: {text}", file=sys.stderr, flush=True)) if progress else (lambda t: None)
    say(f"capacity at the target along the movement: {capacity:.1f} N/m ({cap_record['iterations']} iterations of the static problem)")
    target = {f"{j}.q": float(v) for j, v in zip(arm.joints, qB)}
    fractions = spec.levels.fractions
    levels = [None] * len(fractions)
    stiffer = None
    for i in range(len(fractions) - 1, -1, -1):
        f = fractions[i]
        k = f * capacity
        t0 = time.process_time()
        goals = _goals(G, pB, r.hand_tolerance_m, d, k)
        if stiffer is None:
            guess = StaticProblem(arm, [G.JointTarget(target), G.Effort(),
                                        G.JointStiffness(bounds=(max(r.guess_stiffness, K_MIN), None))]).solve(qB)
            prob = ArmProblem(arm, r.T, r.N, goals, start=start, degree=r.degree)
            sol = prob.solve_staged(guess_alpha=guess.alpha, coarse=r.coarse)
            for _ in range(r.mesh_refinements):
                prob, sol = refine_mesh(sol)
        else:
            prob = ArmProblem(arm, r.T, stiffer["problem"].N, goals, start=start, degree=r.degree,
                              mesh=stiffer["problem"].interval_lengths(), ipopt=REFINE_IPOPT["resimulated"])
            sol = prob.solve(w0=prob.guess_resimulated(stiffer["solution"]))
        levels[i] = stiffer = {"fraction": f, "k": k, "problem": prob, "solution": sol,
                               "cpu_s": time.process_time() - t0,
                               "warm_started_from": None if i == len(fractions) - 1 else fractions[i + 1]}
        say(f"k = {k:.1f} N/m: {sol.status}, {sol.total_iterations} iterations on {prob.N} intervals, "
            f"effort {sol.objective:.5g}")
    ag, an = agonists(arm, qA, qB)
    return {"arm": arm, "agonists": ag, "antagonists": an, "start": start, "hand_start": pA, "hand_target": pB, "direction": d, "capacity": capacity,
            "capacity_record": cap_record, "levels": levels}


def agonists(arm, q_start, q_target):
    """(agonists, antagonists): the muscles whose musculotendon shortens from the start to the
    target posture, and those it lengthens."""
    shorter = arm.lmt(q_target) < arm.lmt(q_start)
    return ([m for m, s in zip(arm.muscles, shorter) if s], [m for m, s in zip(arm.muscles, shorter) if not s])


def _co_contraction(sol, arm, ag, an):
    """Per mesh interval: the smaller of the summed agonist and antagonist drives (co-contraction)."""
    a = sol.alpha
    return np.minimum(a[:, [arm.muscles.index(m) for m in ag]].sum(axis=1),
                      a[:, [arm.muscles.index(m) for m in an]].sum(axis=1))


def evaluate(result, spec) -> dict:
    """Re-simulate every plan and check the claims; per level the numbers and traces."""
    arm, d, pB = result["arm"], result["direction"], result["hand_target"]
    ag, an = result["agonists"], result["antagonists"]
    rows, traces = [], {}
    for lev in result["levels"]:
        sol, prob = lev["solution"], lev["problem"]
        sim = resimulate_cvodes(prob, sol)
        err = sol.hand_error(sim)
        xT = np.asarray(sim.x)[-1]
        Ks = state_stiffness(arm, xT, sol.alpha[-1])
        Kp = state_stiffness(arm, prob.full_state(sol.x[-1]), sol.alpha[-1])
        kd_sim, kd_plan = float(d @ Ks["Kx"] @ d), float(d @ Kp["Kx"] @ d)
        overshoot = float(np.max((sol.hand - pB) @ d))
        cc = _co_contraction(sol, arm, ag, an)
        t_mid = 0.5 * (sol.t[:-1] + sol.t[1:])
        late = t_mid >= sol.t[-1] - 0.2
        rows.append({"fraction": lev["fraction"], "k_N_per_m": lev["k"], "effort_s": sol.objective,
                     "status": sol.status, "success": bool(sol.success), "iterations": sol.total_iterations,
                     "ipopt_s": sol.total_time_s, "cpu_s": lev["cpu_s"], "solves": stage_record(sol),
                     "warm_started_from": lev["warm_started_from"],
                     "resimulation_error_m": float(err.max()), "stiffness_at_T_planned_N_per_m": kd_plan,
                     "stiffness_at_T_resimulated_N_per_m": kd_sim, "Kx_at_T_resimulated": Ks["Kx"].tolist(),
                     "overshoot_m": overshoot,
                     "co_contraction_last_0.2s": float(cc[late].mean()), "co_contraction_before": float(cc[~late].mean())})
        key = f"k{lev['fraction']:g}"
        traces[f"{key}_t"] = sol.t
        traces[f"{key}_alpha"] = sol.alpha
        traces[f"{key}_hand"] = sol.hand
        traces[f"{key}_hand_resimulated"] = np.column_stack([sim["hand.x"], sim["hand.z"]])
        for m in ag + an:
            for a in ("Ia", "II"):
                traces[f"{key}_{m}.{a}"] = np.asarray(sim[f"{m}.{a}"])
    c = spec.check
    efforts = [row["effort_s"] for row in rows]
    checks = {
        "every plan solved": all(row["success"] for row in rows),
        f"every plan re-simulated within {c.resimulation_m * 1e3:g} mm":
            all(row["resimulation_error_m"] <= c.resimulation_m for row in rows),
        f"re-simulated stiffness at T meets the floor within {c.floor_relative:.0%}":
            all(row["stiffness_at_T_resimulated_N_per_m"] >= (1 - c.floor_relative) * row["k_N_per_m"]
                for row in rows if row["k_N_per_m"] > 0),
        "effort rises with k": all(b > a for a, b in zip(efforts, efforts[1:])),
    }
    return {"rows": rows, "traces": traces, "checks": checks}


def run(spec, out_dir: Path, *, progress: bool = True) -> dict:
    """Solve, check, and write ``stiffness_arrival.json``, ``.npz`` and ``.png`` into out_dir."""
    from .figures import draw_stiffness_arrival

    t0 = time.perf_counter()
    result = solve_levels(spec, progress=progress)
    ev = evaluate(result, spec)
    arm = result["arm"]
    summary = {"study": NAME, "title": spec.title,
               "claim": "an end-point stiffness floor at arrival costs effort that rises with the floor; every plan "
                        "is followed by the simulated arm and its final state has the stiffness asked",
               "units": "SI (m, s, N/m; effort: integral of sum alpha^2, s)",
               "muscles": arm.muscles, "agonists": result["agonists"], "antagonists": result["antagonists"],
               "direction": result["direction"].tolist(), "hand_start_m": result["hand_start"].tolist(),
               "hand_target_m": result["hand_target"].tolist(), "capacity_N_per_m": result["capacity"],
               "capacity_solves": result["capacity_record"], "levels": ev["rows"], "checks": ev["checks"],
               "claim_holds": all(ev["checks"].values()), "wall_s": time.perf_counter() - t0,
               "solves": [{"name": "capacity (static problem)", "iterations": result["capacity_record"]["iterations"],
                           "time_s": None, "cpu_s": result["capacity_record"]["cpu_s"]}]
               + [{"name": f"k = {r['k_N_per_m']:.1f} N/m", "iterations": r["iterations"], "time_s": r["ipopt_s"],
                   "cpu_s": r["cpu_s"]} for r in ev["rows"]]}
    out = Path(out_dir)
    write_summary(out, NAME, summary)
    write_arrays(out, NAME, ev["traces"])
    draw_stiffness_arrival(summary, ev["traces"], out / f"{NAME}.png")
    return summary
