"""Holding against a perturbation with a stiffness floor at every mesh point.

The arm at posture B of problems/stiffness_ladder.toml, displaced by ``perturbation_deg``
with its muscles settled there under B's least-effort static pattern of joint-stiffness
floor k (as if it had held B with that pattern and had just been displaced), must be back at
B at rest after T s with the least effort (integral of sum alpha^2; or with ``objective =
"deviation"`` the least drive beyond that static pattern, integral of sum (alpha -
alpha_static)^2), and with
lambda_min(K_q) >= k at every mesh point (the static stiffness at the state's joint angles
and fascicle lengths under the interval's drive), for k from ``fractions`` of B's capacity
(:func:`~armocp.ocp.stiffness_capacity`).

The trade-off: a stiffer hold costs co-contraction throughout; the corrective drive beyond
the co-contraction, and how far the arm strays from B, are reported against k.  (The
least-effort objective with the floor at every mesh point is much harder for IPOPT: on 20
intervals it did not converge in 320 iterations; measurements: docs/performance.md.)  Checked: the
floor met at every mesh point of the plan and of its CVODES re-simulation (within
``floor_relative``), the re-simulation within ``resimulation_m`` of the plan, the effort
rising with k.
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
from .arm_checks import hand_of, resimulate_cvodes, stage_record, state_stiffness

NAME = "hold_floor"


class ArmTable(schema.Strict):
    config: Literal["va6"] = "va6"
    smooth: float = Field(20.0, gt=0)


class HoldTable(schema.Strict):
    q_deg: dict[str, float]
    perturbation_deg: dict[str, float]
    T: float = Field(0.5, gt=0)
    N: int = Field(50, ge=2)
    coarse: int | None = Field(10, ge=2)
    objective: Literal["effort", "deviation"] = "deviation"


class LevelsTable(schema.Strict):
    fractions: list[float] = Field([0.2, 0.4, 0.6, 0.8], min_length=2)


class CheckTable(schema.Strict):
    resimulation_m: float = Field(0.001, gt=0)
    floor_relative: float = Field(0.02, ge=0, lt=1)


class HoldFloor(StudyHeader):
    study: Literal["hold_floor"]
    arm: ArmTable = ArmTable()
    hold: HoldTable
    levels: LevelsTable = LevelsTable()
    check: CheckTable = CheckTable()


SCHEMA = HoldFloor


def check(spec, where: str) -> None:
    """The posture and perturbation name the arm's joints; the fractions rise within (0, 1)."""
    from ..problems import check_angles, check_names

    check_angles(spec.hold.q_deg, spec.arm.config, f"{where}: hold.q_deg")
    check_names(spec.hold.perturbation_deg, spec.arm.config, f"{where}: hold.perturbation_deg", "joint")
    f = spec.levels.fractions
    if f[0] <= 0 or any(b <= a for a, b in zip(f, f[1:])) or f[-1] >= 1:
        raise ModelFileError(f"{where}: levels.fractions = {f}: expected rising fractions of the capacity in (0, 1)")


def floor_throughout(k: float):
    """lambda_min(K_q) >= k at every mesh point (:class:`~armocp.ocp.goals.JointStiffness`
    at every mesh point: its rows follow the mesh when the problem is remeshed)."""
    from ..ocp import goals as G

    return G.JointStiffness(at="every", bounds=(k, None), name="stiffness floor throughout")


def hold_goals(target: dict, k: float, alpha, objective: str) -> list:
    """The hold's goals: the objective (least effort, or least drive beyond the static
    pattern ``alpha``), back at ``target`` (joint angles, rad) at rest at T, the floor k."""
    from ..ocp import goals as G

    cost = G.Effort() if objective == "effort" else G.Deviation(alpha)
    return [cost, G.JointTarget(target), G.AtRest(), floor_throughout(k)]


def solve_level(arm, goals, x_start, alpha, hold, previous):
    """One level's hold: warm-started from the previous level's plan when there is one (its
    drive beyond its static pattern added to this level's pattern and re-simulated from this
    level's start, its multipliers, IPOPT's warm-start options :data:`REFINE_IPOPT
    <armocp.ocp.recipes.REFINE_IPOPT>`), else (or if that solve fails) solved on
    ``hold.coarse`` intervals first from the static pattern and refined.  The neighbouring
    level's plan is close: from it IPOPT needs a fraction of the iterations of the staged
    solve (measurements: docs/performance.md).  Returns (problem, solution); the solution's
    ``stages`` include a failed warm start."""
    from ..errors import SolverError
    from ..ocp import ArmProblem
    from ..ocp.recipes import REFINE_IPOPT

    failed = []
    if previous is not None:
        prev = previous["solution"]
        prob = ArmProblem(arm, hold.T, hold.N, goals, start=x_start, ipopt=REFINE_IPOPT["resimulated"])
        drive = [i for i, n in enumerate(prob.ode.u_names) if n.startswith("alpha.")]
        U = prev.u.copy()
        U[:, drive] += alpha - np.clip(previous["static"].alpha, 0, 1)
        try:
            return prob, prob.solve(w0=prob.guess_controls(prob.x0, U), lam0=(prev.lam_x, prev.lam_g))
        except SolverError as exc:
            failed = exc.result.stages
    prob = ArmProblem(arm, hold.T, hold.N, goals, start=x_start)
    sol = prob.solve_staged(guess_alpha=alpha, coarse=hold.coarse, reach=False)
    sol.stages = failed + sol.stages
    return prob, sol


def solve_levels(spec, *, progress: bool = True) -> dict:
    """Per level the static pattern, the problem and its plan (module docstring)."""
    from ..arm import VirtualArm
    from ..ocp import solve_posture, stiffness_capacity

    h = spec.hold
    arm = VirtualArm(spec.arm.config, smooth=spec.arm.smooth)
    q = np.radians([h.q_deg[j] for j in arm.joints])
    dq = np.radians([h.perturbation_deg.get(j, 0.0) for j in arm.joints])
    t0 = time.process_time()
    capacity = float(stiffness_capacity(arm, q).k_floor)
    say = (lambda text: print(f"armocp study {NAME}: {text}", file=sys.stderr, flush=True)) if progress else (lambda t: None)
    say(f"capacity lambda_min(K_q) at the posture: {capacity:.3f} N m/rad")
    target = {f"{j}.q": float(v) for j, v in zip(arm.joints, q)}
    levels = []
    for f in spec.levels.fractions:
        k = f * capacity
        c0 = time.process_time()
        static = solve_posture(arm, q, stiffness=k)
        alpha = np.clip(static.alpha, 0, 1)
        x_start = arm.steady_state(q + dq, alpha, static.gamma, static.gamma)
        prob, sol = solve_level(arm, hold_goals(target, k, alpha, h.objective), x_start, alpha, h,
                                levels[-1] if levels else None)
        levels.append({"fraction": f, "k": k, "static": static, "start": x_start, "problem": prob, "solution": sol,
                       "cpu_s": time.process_time() - c0})
        say(f"k = {k:.2f} N m/rad: {sol.status}, {sol.total_iterations} iterations, objective {sol.objective:.5g}")
    return {"arm": arm, "q": q, "dq": dq, "capacity": capacity, "capacity_cpu_s": time.process_time() - t0,
            "levels": levels}


def evaluate(result, spec) -> dict:
    """Re-simulate every plan; the floor at every mesh point, deviations, effort split."""
    arm, q_hold = result["arm"], result["q"]
    rows, traces = [], {}
    iq = [arm.index(f"{j}.q") for j in arm.joints]
    for lev in result["levels"]:
        sol, prob, k = lev["solution"], lev["problem"], lev["k"]
        sim = resimulate_cvodes(prob, sol)
        X = np.asarray(sim.x)
        drive = [sol.alpha[max(i - 1, 0)] for i in range(len(sol.t))]  # the interval ending at each mesh point
        lam_sim = np.array([np.linalg.eigvalsh(state_stiffness(arm, X[i], drive[i])["Kq"])[0] for i in range(len(sol.t))])
        lam_plan = np.array([np.linalg.eigvalsh(state_stiffness(arm, prob.full_state(sol.x[i]), drive[i])["Kq"])[0]
                             for i in range(len(sol.t))])
        qs = np.column_stack([sol[f"{j}.q"] for j in arm.joints])
        dev = np.degrees(np.linalg.norm(qs - q_hold, axis=1))
        dq0 = result["dq"] / np.linalg.norm(result["dq"])
        overshoot = float(np.degrees(np.max(-(qs - q_hold) @ dq0)))
        a_static = np.clip(lev["static"].alpha, 0, 1)
        dt = np.diff(sol.t)
        corrective = float(np.sum(dt * np.sum((sol.alpha - a_static) ** 2, axis=1)))
        hand = np.column_stack([sol["hand.x"], sol["hand.z"]])
        hand_dev = np.linalg.norm(hand - hand_of(arm, q_hold), axis=1)
        rows.append({"fraction": lev["fraction"], "k_Nm_per_rad": k, "effort_s": float(np.sum(np.diff(sol.t) * np.sum(sol.alpha ** 2, axis=1))),
                     "static_pattern_effort_s": float(np.sum(a_static ** 2) * sol.t[-1]),
                     "corrective_drive_s": corrective, "status": sol.status, "success": bool(sol.success),
                     "iterations": sol.total_iterations, "ipopt_s": sol.total_time_s, "cpu_s": lev["cpu_s"],
                     "solves": stage_record(sol), "resimulation_error_m": float(sol.hand_error(sim).max()),
                     "lambda_min_planned_min": float(lam_plan.min()), "lambda_min_resimulated_min": float(lam_sim.min()),
                     "peak_deviation_deg": float(dev.max()), "rms_deviation_deg": float(np.sqrt(np.mean(dev ** 2))),
                     "overshoot_deg": overshoot, "peak_hand_deviation_m": float(hand_dev.max()),
                     "final_deviation_deg": float(dev[-1])})
        key = f"k{lev['fraction']:g}"
        traces.update({f"{key}_t": sol.t, f"{key}_alpha": sol.alpha, f"{key}_q": qs,
                       f"{key}_q_resimulated": X[:, iq], f"{key}_lambda_min_resimulated": lam_sim,
                       f"{key}_alpha_static": a_static})
    c = spec.check
    efforts = [r["effort_s"] for r in rows]
    checks = {
        "every plan solved": all(r["success"] for r in rows),
        f"every plan re-simulated within {c.resimulation_m * 1e3:g} mm":
            all(r["resimulation_error_m"] <= c.resimulation_m for r in rows),
        f"floor met at every mesh point of the plan and its re-simulation within {c.floor_relative:.0%}":
            all(min(r["lambda_min_planned_min"], r["lambda_min_resimulated_min"]) >= (1 - c.floor_relative) * r["k_Nm_per_rad"]
                for r in rows),
        "effort rises with k": all(b > a for a, b in zip(efforts, efforts[1:])),
    }
    return {"rows": rows, "traces": traces, "checks": checks}


def run(spec, out_dir: Path, *, progress: bool = True) -> dict:
    """Solve, check, and write ``hold_floor.json``, ``.npz`` and ``.png`` into out_dir."""
    from .figures import draw_hold_floor

    t0 = time.perf_counter()
    result = solve_levels(spec, progress=progress)
    ev = evaluate(result, spec)
    summary = {"study": NAME, "title": spec.title,
               "claim": "a joint-stiffness floor held throughout a hold against a perturbation costs effort that rises "
                        "with the floor; reported against it: the corrective drive and the deviation",
               "units": "SI (N m/rad, s, m; angles in deg; effort: integral of sum alpha^2, s)",
               "muscles": result["arm"].muscles, "q_deg": np.degrees(result["q"]).tolist(),
               "perturbation_deg": np.degrees(result["dq"]).tolist(), "capacity_Nm_per_rad": result["capacity"],
               "levels": ev["rows"], "checks": ev["checks"], "claim_holds": all(ev["checks"].values()),
               "wall_s": time.perf_counter() - t0,
               "solves": [{"name": f"k = {r['k_Nm_per_rad']:.2f} N m/rad", "iterations": r["iterations"],
                           "time_s": r["ipopt_s"], "cpu_s": r["cpu_s"]} for r in ev["rows"]]}
    out = Path(out_dir)
    write_summary(out, NAME, summary)
    write_arrays(out, NAME, ev["traces"])
    draw_hold_floor(summary, ev["traces"], out / f"{NAME}.png")
    return summary
