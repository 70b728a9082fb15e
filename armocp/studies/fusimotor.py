"""Fusimotor control during a reach: can gamma drives keep the prime movers' spindles in
their working range while the arm moves, and what do they do against alpha?

During a reach the shortening agonists' spindles unload and their Ia falls silent, the
lengthening antagonists' are stretched and fire fast; with the fusimotor drives held
(gamma_stat = gamma_dyn = ``gamma_fixed``) the plain least-effort reach's Ia leaves a band
such as 20-80 pulses/s.  Posed as an optimisation (:class:`~armocp.ocp.arm_problem.ArmProblem`
with ``gamma=True``: gamma_stat and gamma_dyn of every muscle as controls in [0, 1], the
spindle states in the problem): the reach from the start posture to the target's joint angles
at rest in T s with the Ia of the band muscles within the band at every mesh point
(:class:`~armocp.ocp.goals.OutputBand`), least integral of sum alpha^2 + c sum gamma^2.

The spindles' initial states are not fixed: the arm starts at rest at the start posture with
its muscles settled, and its spindles settled under the fusimotor drive of the first interval
(:class:`SpindlesSettled`), the fusimotor set the plan chooses before the movement; with them
fixed at gamma_fixed the band could not hold at t = 0 whatever the drives.  The problem is
solved on a coarse mesh first from the plain reach (its drives, gammas at gamma_fixed,
re-simulated: the dynamics hold, the band does not) and refined to the plain reach's mesh.
The band's rows are the rates in hundreds of pulses/s (:class:`ScaledBand`): in pulses/s
they weigh ~100 times the collocation defects, and IPOPT took 549 iterations on 10 intervals
from the same guess against 32 scaled (measurements: docs/performance.md).

Checks: the plain reach re-simulated with gamma_fixed leaves the band at some mesh point;
the optimal plan's Ia (the problem's own outputs) keeps it at every mesh point; its
re-simulation by the whole arm follows the planned hand within ``tolerance_m`` and the
re-simulated Ia stays within ``Ia_tolerance_pps`` of the band.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import Field

from .. import schema
from ..ocp import goals as G
from . import StudyHeader, write_arrays, write_summary
from .minimum_time import JointPosture, StudyArm, postures

__all__ = ["FusimotorStudy", "SCHEMA", "run", "SpindlesSettled", "fusimotor_problem",
           "solve_fusimotor", "band_violation", "ScaledBand", "IA_SCALE", "gamma_names", "guess_from_drives"]


#: pulses/s: the Ia band's rows are in units of this rate
IA_SCALE = 100.0


class FusimotorMesh(schema.Strict):
    T_s: float = Field(0.8, gt=0)
    N: int = Field(50, ge=2)
    coarse: int | None = Field(10, ge=2)      # the first mesh of both reaches' staged solves


class Band(schema.Strict):
    muscles: list[str] = Field(["DP", "PC", "BS", "Tlt"], min_length=1)
    Ia_pps: list[float] = Field([20.0, 80.0], min_length=2, max_length=2)


class FusimotorStudy(StudyHeader):
    study: Literal["fusimotor"]
    arm: StudyArm = StudyArm()
    start: JointPosture
    target: JointPosture
    problem: FusimotorMesh = FusimotorMesh()
    band: Band = Band()
    gamma_weight: float = Field(0.1, ge=0)       # c in sum alpha^2 + c sum gamma^2
    gamma_fixed: float = Field(0.3, ge=0, le=1)  # the plain reach's held fusimotor drive
    tolerance_m: float = Field(1e-3, gt=0)
    Ia_tolerance_pps: float = Field(2.0, ge=0)   # re-simulated Ia against the band
    ipopt: dict[str, int | float | str] = {}


SCHEMA = FusimotorStudy


def check(spec: FusimotorStudy, where: str) -> None:
    from ..configurations import configuration
    from ..errors import ModelFileError

    lo, hi = spec.band.Ia_pps
    if not 0 <= lo < hi:
        raise ModelFileError(f"{where}: band.Ia_pps = [{lo:g}, {hi:g}]; expected 0 <= low < high (pulses/s)")
    known = list(configuration(spec.arm.config).muscles)
    bad = [m for m in spec.band.muscles if m not in known]
    if bad:
        raise ModelFileError(f"{where}: band.muscles names {bad}, not muscles of {spec.arm.config} ({known})")


class SpindlesSettled(G.Goal):
    """Every spindle state settled at t = 0 under the controls of the first interval
    (derivatives zero; the polar-region speeds' divided by their defect scale)."""

    def __init__(self, *, name=None):
        super().__init__(name=name or "spindles settled at the start")

    def quantity(self, pts):
        ode = pts.ode
        rows = [i for i, n in enumerate(ode.x_names) if ".spindle." in n]
        xdot = ode.f(pts.x(0), pts.u(0))
        return xdot[rows] * ca.DM(1.0 / ode.defect_scale[rows])


class ScaledBand(G.OutputBand):
    """An :class:`~armocp.ocp.goals.OutputBand` whose rows are the signal divided by ``scale``
    (an Ia band in hundreds of pulses/s: rows of O(1) like the collocation defects')."""

    def __init__(self, signal, bounds, *, scale: float, over, name=None):
        super().__init__(signal, tuple(None if b is None else b / scale for b in bounds), over=over, name=name)
        self.scale = float(scale)

    def row(self, value):
        return value / self.scale


def gamma_names(arm) -> list:
    return [f"gamma_{k}.{m}" for k in ("stat", "dyn") for m in arm.muscles]


def fusimotor_problem(arm, start, target, *, T: float, N: int, band_muscles, band, gamma_weight: float,
                      ipopt=None):
    """The reach with gammas as controls and the Ia band (module docstring) on N intervals.
    Returns the ArmProblem, whose ``x0`` is the start with the spindles settled at
    gamma_stat = gamma_dyn = 0.3 (the guess's start; the plan's are free)."""
    from ..ocp import ArmProblem

    plain = ArmProblem(arm, T, N, [], gamma=True)
    names = plain.ode.x_names
    x0 = plain.reduce(start.state())
    fixed = [n for n in names if ".spindle." not in n]
    goals = [G.InitialState([x0[names.index(n)] for n in fixed], fixed, name="start (joints, muscles)"),
             SpindlesSettled(), G.Effort(), G.Effort(gamma_names(arm), weight=gamma_weight, name="fusimotor effort"),
             G.JointTarget(dict(zip([f"{j}.q" for j in arm.joints], target.q))), G.AtRest()]
    goals += [ScaledBand(f"{m}.Ia", band, scale=IA_SCALE, over=(0.0, T), name=f"{m}.Ia band") for m in band_muscles]
    prob = ArmProblem(arm, T, N, goals, gamma=True, ipopt=ipopt)
    prob.x0 = x0
    return prob


def guess_from_drives(prob, alpha, gamma: float) -> np.ndarray:
    """A guess that satisfies the dynamics: the whole arm simulated from ``prob.x0`` under the
    drives ``alpha`` (N x muscles, per interval) with every gamma at ``gamma``, sampled at
    every mesh and collocation point."""
    arm = prob.arm
    U = np.array([[alpha[k, arm.muscles.index(n.split(".", 1)[1])] if n.startswith("alpha.") else gamma
                   for n in prob.ode.u_names] for k in range(prob.N)])
    return prob.guess_controls(prob.x0, U)


def solve_fusimotor(arm, start, target, plain, *, band_muscles, band, gamma_weight: float, gamma_fixed: float,
                    coarse: int | None = 10, ipopt=None, progress=None):
    """The fusimotor reach in the duration of the plain least-effort reach ``plain`` (an
    ArmSolution of the same arm, start and target) on its N intervals: solved on ``coarse``
    intervals first (None or not below N: directly) from the plain reach's drives (at each
    interval's midpoint) with every gamma at ``gamma_fixed``, re-simulated, then refined to N
    (:func:`armocp.ocp.recipes.refine`).  ``progress(stage)`` after each solve.  Returns the
    solution (its ``stages``: every solve)."""
    from ..ocp.recipes import stage_meshes, refine

    T, N = float(plain.t[-1]), len(plain.t) - 1
    first, *finer = stage_meshes(coarse, N)
    prob = fusimotor_problem(arm, start, target, T=T, N=first, band_muscles=band_muscles, band=band,
                             gamma_weight=gamma_weight, ipopt=ipopt)
    mid = (np.arange(first) + 0.5) * (T / first)
    alpha = plain.alpha[np.minimum(np.searchsorted(plain.t, mid, side="right") - 1, N - 1)]
    sol = prob.solve(w0=guess_from_drives(prob, alpha, gamma_fixed))
    if progress:
        progress(sol.stages[-1])
    for n in finer:
        _, sol = refine(sol, n, ipopt=ipopt)
        if progress:
            progress(sol.stages[-1])
    return sol


def band_violation(ia, band) -> float:
    """The largest distance (pulses/s) of the rates ``ia`` outside ``band`` (0 inside)."""
    ia = np.asarray(ia, float)
    return float(max(0.0, np.max(band[0] - ia), np.max(ia - band[1])))


def _ia_record(traces, muscles, band):
    return {m: {"min_pps": float(np.min(traces[m])), "max_pps": float(np.max(traces[m])),
                "outside_pps": band_violation(traces[m], band),
                "mesh_points_outside": int(np.sum((traces[m] < band[0] - 1e-6) | (traces[m] > band[1] + 1e-6)))}
            for m in muscles}


def run(spec: FusimotorStudy, out_dir: Path, *, progress: bool = True) -> dict:
    """Solve the plain reach (gammas held) and the fusimotor reach, check them, write
    ``fusimotor.json`` / ``.npz``, the plans' files (``plan_*.csv`` ...) and
    ``fusimotor.png`` into ``out_dir``; returns the summary."""
    from .. import interrupts
    from ..ocp.recipes import reach_problem

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pr, band, muscles = spec.problem, tuple(spec.band.Ia_pps), list(spec.band.muscles)
    arm, start, target = postures(spec)

    def line(stage):
        if progress:
            print(f"armocp study fusimotor: {stage.get('stage', 'plain reach')}: N = {stage['N']}: {stage['status']}, "
                  f"{stage['iterations']} iterations, {stage['time_s']:.1f} s", file=sys.stderr, flush=True)

    t0 = time.process_time()
    _, plain = reach_problem(start, target, T=pr.T_s, N=pr.N, coarse=pr.coarse)
    cpu_plain = time.process_time() - t0
    for st in plain.stages:
        line(st)
    plain_sim = plain.resimulate(gamma=spec.gamma_fixed)
    interrupts.checkpoint("after the plain reach")
    t0 = time.process_time()
    sol = solve_fusimotor(arm, start, target, plain, band_muscles=muscles, band=band, gamma_weight=spec.gamma_weight,
                          gamma_fixed=spec.gamma_fixed, coarse=pr.coarse, ipopt=dict(spec.ipopt),
                          progress=lambda st: line(dict(st, stage="fusimotor reach")))
    cpu_fm = time.process_time() - t0
    sim = sol.resimulate()
    planned = {m: sol[f"{m}.Ia"] for m in muscles}
    resim = {m: sim[f"{m}.Ia"] for m in muscles}
    fixed = {m: plain_sim[f"{m}.Ia"] for m in muscles}
    err_plain, err = plain.hand_error(plain_sim), sol.hand_error(sim)
    gam = {n: sol[n] for n in gamma_names(arm)}
    checks = {"fixed_gamma_leaves_band": any(band_violation(fixed[m], band) > 0 for m in muscles),
              "optimal_gamma_keeps_band": all(band_violation(planned[m], band) <= 1e-6 for m in muscles),
              "resimulation_within_tolerance": bool(err.max() <= spec.tolerance_m),
              "resimulated_Ia_near_band": all(band_violation(resim[m], band) <= spec.Ia_tolerance_pps for m in muscles)}
    summary = {
        "study": "fusimotor", "title": spec.title, "units": "s, m, mm, pulses/s; drives dimensionless",
        "band_pps": list(band), "band_muscles": muscles, "gamma_weight": spec.gamma_weight,
        "mesh": {"T_s": pr.T_s, "N": pr.N, "degree": 2},
        "plain_reach": {"effort_s": plain.objective, "gamma": spec.gamma_fixed,
                        "resimulation_error_mm": float(1e3 * err_plain.max()), "Ia": _ia_record(fixed, muscles, band),
                        "iterations": plain.total_iterations, "ipopt_time_s": plain.total_time_s,
                        "cpu_time_s": cpu_plain, "stages": plain.stages},
        "fusimotor_reach": {"objective": sol.objective, "effort_s": float(sol.goals["effort"]),
                            "fusimotor_effort_s": float(sol.goals["fusimotor effort"]),   # integral of sum gamma^2
                            "resimulation_error_mm": float(1e3 * err.max()),
                            "Ia_planned": _ia_record(planned, muscles, band),
                            "Ia_resimulated": _ia_record(resim, muscles, band),
                            "gamma_mean": {n: float(np.mean(v)) for n, v in gam.items()},
                            "gamma_max": {n: float(np.max(v)) for n, v in gam.items()},
                            "iterations": sum(st["iterations"] for st in sol.stages),
                            "ipopt_time_s": float(sum(st["time_s"] for st in sol.stages)),
                            "cpu_time_s": cpu_fm, "stages": sol.stages},
        "checks": checks, "claim_holds": all(checks.values())}
    summary["solves"] = [{"name": f"{what}, N = {st['N']}", "iterations": st["iterations"], "time_s": st["time_s"],
                          **({"cpu_s": rec["cpu_time_s"]} if st is rec["stages"][-1] else {})}
                         for what, rec in (("plain reach", summary["plain_reach"]),
                                           ("fusimotor reach", summary["fusimotor_reach"])) for st in rec["stages"]]
    plain.save(out, stem="plan_plain_reach")
    sol.save(out, stem="plan_fusimotor")
    arrays = {"t": sol.t, "muscles": np.array(arm.muscles), "band_muscles": np.array(muscles),
              "alpha_plain": plain.alpha, "alpha": sol.alpha,
              **{f"{n}": v for n, v in gam.items()},
              **{f"{m}.Ia_planned": planned[m] for m in muscles}, **{f"{m}.Ia_resimulated": resim[m] for m in muscles},
              **{f"{m}.Ia_fixed_gamma": fixed[m] for m in muscles}}
    write_arrays(out, "fusimotor", arrays)
    draw(sol, plain, planned, resim, fixed, band, muscles, out / "fusimotor.png", title=spec.title,
         gamma_fixed=spec.gamma_fixed)
    write_summary(out, "fusimotor", summary)
    return summary


def draw(sol, plain, planned, resim, fixed, band, muscles, path, title: str = "", gamma_fixed: float = 0.3) -> Path:
    """One column per band muscle: its Ia (fixed gamma, optimal gamma planned and
    re-simulated) against the band, and its gamma_stat, gamma_dyn and alpha against time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..figures import save_png

    t = sol.t
    fig, axes = plt.subplots(2, len(muscles), figsize=(4.2 * len(muscles), 7.5), sharex=True, squeeze=False,
                             constrained_layout=True)
    for j, m in enumerate(muscles):
        ax = axes[0, j]
        ax.axhspan(band[0], band[1], color="0.9", label="band")
        ax.plot(plain.t, fixed[m], "r-", label=f"plain reach, gamma = {gamma_fixed:g}")
        ax.plot(t, planned[m], "k.-", label="optimal gamma (plan)")
        ax.plot(t, resim[m], "c--", label="optimal gamma (re-simulated)")
        ax.set_title(f"{m}: Ia")
        ax.set_ylabel("Ia (pulses/s)")
        ax = axes[1, j]
        for name, style, label in ((f"gamma_stat.{m}", "b-", "gamma_stat"), (f"gamma_dyn.{m}", "m-", "gamma_dyn"),
                                   (f"alpha.{m}", "k-", "alpha")):
            v = sol[name]
            ax.step(t, np.append(v, v[-1]), style, where="post", label=label)
        a = plain[f"alpha.{m}"]
        ax.step(plain.t, np.append(a, a[-1]), "k:", where="post", label="alpha, plain reach")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("drive (-)")
        ax.set_title(f"{m}: fusimotor and alpha drives")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return save_png(fig, path)
