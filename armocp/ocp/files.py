"""Optimal-control problem files (``kind = "ocp"``): an arm, a mesh, a start posture, goals.

A file names the arm (``[arm]``), the horizon and mesh (``[problem]``: T s, N intervals, the
coarse first mesh of the staged solve, degree, scheme), the start (``[start]``: the arm at rest
at a posture, its muscles settled under the least-effort static pattern with a stiffness floor),
the initial guess (``[guess]``: the arm simulated from the start under the static pattern of
another posture, or the start held), the solver (``[solver]``) and the goals as a list of
tables (``[[goal]]`` with ``type = "effort" | "deviation" | "hand_at" | "joint_target" |
"at_rest" | "settled" | "state" | "output_band" | "output_tracking" | "periodic" |
"joint_stiffness" | "endpoint_stiffness"``).  Angles are in degrees only in keys ending
``_deg``; everything else is SI.  A stiffness goal with ``maximise = w`` is a reward (its
value times w subtracted from the cost, :class:`~armocp.ocp.goals.Maximise`).  The schema is strict (:mod:`armocp.schema`): an unknown key
or a wrong type is an error naming the key.  See ``armocp/problems/ocp_*.toml``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import Field

from .. import schema
from ..errors import ModelFileError, SolverError
from . import goals as G

__all__ = ["OCPFile", "read_ocp", "build", "run_ocp"]

At = Union[Literal["initial", "final"], float]
#: a stiffness goal's time: also "every" (one row per mesh point)
StiffnessAt = Union[Literal["initial", "final", "every"], float]


class ArmTable(schema.Strict):
    config: Literal["va6", "va15"] = "va6"
    smooth: float = Field(20.0, gt=0)


class ProblemTable(schema.Strict):
    T: float = Field(gt=0)
    N: int = Field(ge=2)
    coarse: int | None = Field(10, ge=2)
    degree: int = Field(2, ge=1, le=9)
    scheme: Literal["radau", "legendre"] = "radau"


class Posture(schema.Strict):
    """A posture by joint angles (deg) or hand position (m), held by the least-effort static
    pattern whose joint stiffness has its smallest eigenvalue >= ``stiffness`` (N m/rad)."""

    q_deg: dict[str, float] | None = None
    hand_m: dict[Literal["x", "z"], float] | None = None
    stiffness: float = Field(0.0, ge=0)


class StartTable(Posture):
    """The start: the arm at rest at the posture, or displaced from it by ``perturbation_deg``,
    with every muscle settled under the posture's static pattern."""

    perturbation_deg: dict[str, float] | None = None


class GuessTable(schema.Strict):
    kind: Literal["simulated", "constant"] = "simulated"
    posture: Posture | None = None


class SolverTable(schema.Strict):
    first: Literal["monotone", "adaptive"] = "monotone"
    retry: bool = True
    ipopt: dict[str, Union[int, float, str]] = {}


class _Goal(schema.Strict):
    name: str | None = None


class EffortGoal(_Goal):
    type: Literal["effort"]
    weight: float | None = 1.0
    max: float | None = None
    power: float = Field(2.0, ge=1)
    weights: dict[str, float] = {}


class DeviationGoal(_Goal):
    type: Literal["deviation"]
    reference: Literal["start", "guess"] = "start"
    weight: float = 1.0


class HandAtGoal(_Goal):
    type: Literal["hand_at"]
    target_m: dict[Literal["x", "z"], float]
    at: At = "final"
    tolerance_m: float | None = Field(None, ge=0)
    weight: float | None = None


class JointTargetGoal(_Goal):
    type: Literal["joint_target"]
    q_deg: dict[str, float]
    at: At = "final"
    tolerance_deg: float | None = Field(None, ge=0)
    weight: float | None = None


class AtRestGoal(_Goal):
    type: Literal["at_rest"]
    at: At = "final"


class SettledGoal(_Goal):
    type: Literal["settled"]
    at: At = "final"


class StateGoal(_Goal):
    type: Literal["state"]
    values: dict[str, float]
    at: At = "final"
    tolerance: float | None = Field(None, ge=0)
    weight: float | None = None


class OutputBandGoal(_Goal):
    type: Literal["output_band"]
    signal: str
    min: float | None = None
    max: float | None = None
    at: At | None = None
    over: list[float] | None = Field(None, min_length=2, max_length=2)


class OutputTrackingGoal(_Goal):
    type: Literal["output_tracking"]
    signal: str
    value: float
    over: list[float] | None = Field(None, min_length=2, max_length=2)
    weight: float = 1.0


class PeriodicGoal(_Goal):
    type: Literal["periodic"]
    names: list[str] | None = None


class JointStiffnessGoal(_Goal):
    type: Literal["joint_stiffness"]
    at: StiffnessAt = "final"
    direction: list[float] | None = Field(None, min_length=2, max_length=2)
    min: float | None = None
    max: float | None = None
    weight: float | None = None
    maximise: float | None = Field(None, gt=0)   # weight of the stiffness as a reward (instead of min/max/weight)


class EndpointStiffnessGoal(_Goal):
    type: Literal["endpoint_stiffness"]
    at: StiffnessAt = "final"
    direction: list[float] | None = Field(None, min_length=2, max_length=2)
    measure: Literal["area", "minor"] | None = None
    min: float | None = None
    max: float | None = None
    weight: float | None = None
    maximise: float | None = Field(None, gt=0)   # weight of the stiffness as a reward (instead of min/max/weight)


AnyGoal = Annotated[Union[EffortGoal, DeviationGoal, HandAtGoal, JointTargetGoal, AtRestGoal, SettledGoal, StateGoal,
                          OutputBandGoal, OutputTrackingGoal, PeriodicGoal, JointStiffnessGoal, EndpointStiffnessGoal],
                    Field(discriminator="type")]


@schema.register("ocp")
class OCPFile(schema.Strict):
    kind: Literal["ocp"]
    title: str = "optimal control"
    arm: ArmTable = ArmTable()
    problem: ProblemTable
    start: StartTable
    guess: GuessTable = GuessTable()
    solver: SolverTable = SolverTable()
    goal: list[AnyGoal] = Field(min_length=1)


def read_ocp(path) -> OCPFile:
    """Read and validate an ocp problem file (a path, or a name among the shipped problems)."""
    from ..problems import check_angles, check_names, problem_path

    path = problem_path(path)
    spec = schema.read(path, "ocp")
    cfg, where = spec.arm.config, str(path)
    postures = {"start": spec.start, "guess.posture": spec.guess.posture}
    for key, posture in postures.items():
        if posture is not None and posture.q_deg is not None:
            check_angles(posture.q_deg, cfg, f"{where}: {key}.q_deg")
    if spec.start.perturbation_deg:
        check_names(spec.start.perturbation_deg, cfg, f"{where}: start.perturbation_deg", "joint")
    for k, goal in enumerate(spec.goal):
        if isinstance(goal, JointTargetGoal):
            check_names(goal.q_deg, cfg, f"{where}: goal[{k}].q_deg", "joint")
        if isinstance(goal, EffortGoal) and goal.weights:
            check_names(goal.weights, cfg, f"{where}: goal[{k}].weights", "muscle")
    return spec


def _bounds(g):
    return None if g.min is None and g.max is None else (g.min, g.max)


def _goal(g, arm, patterns, where):
    """The goal object of one [[goal]] table."""
    kw = {"name": g.name} if g.name else {}
    if g.type == "effort":
        return G.Effort(weights={f"alpha.{m}": w for m, w in g.weights.items()}, power=g.power,
                        weight=None if g.max is not None else g.weight,
                        bounds=None if g.max is None else (None, g.max), **kw)
    if g.type == "deviation":
        return G.Deviation(np.clip(patterns[g.reference].alpha, 0, 1), weight=g.weight, **kw)
    if g.type == "hand_at":
        return G.HandAt((g.target_m["x"], g.target_m["z"]), at=g.at, tolerance=g.tolerance_m, weight=g.weight,
                        **kw)
    if g.type == "joint_target":
        unknown = sorted(set(g.q_deg) - set(arm.joints))
        if unknown:
            raise ModelFileError(f"{where}: joint_target q_deg names unknown joint(s) {unknown}; joints: {arm.joints}")
        tol = None if g.tolerance_deg is None else math.radians(g.tolerance_deg)
        return G.JointTarget({f"{j}.q": math.radians(v) for j, v in g.q_deg.items()}, at=g.at, tolerance=tol,
                             weight=g.weight, **kw)
    if g.type == "at_rest":
        return G.AtRest(at=g.at, **kw)
    if g.type == "settled":
        return G.Settled(at=g.at, **kw)
    if g.type == "state":
        return G.StateAt(dict(g.values), at=g.at, tolerance=g.tolerance, weight=g.weight, **kw)
    if g.type == "output_band":
        return G.OutputBand(g.signal, (g.min, g.max), at=g.at, over=g.over, **kw)
    if g.type == "output_tracking":
        return G.OutputTracking(g.signal, g.value, over=g.over, weight=g.weight, **kw)
    if g.type == "periodic":
        return G.Periodic(g.names, **kw)
    # a stiffness goal: a bound or a cost, or with maximise = w a reward
    make, of = (G.JointStiffness, {}) if g.type == "joint_stiffness" else (G.EndpointStiffness, {"measure": g.measure})
    if g.maximise is None:
        return make(at=g.at, direction=g.direction, bounds=_bounds(g), weight=g.weight, **of, **kw)
    if _bounds(g) is not None or g.weight is not None:
        raise ModelFileError(f"{where}: {g.type} with maximise = {g.maximise:g} takes no min, max or weight; "
                             f"bound the stiffness in a second [[goal]]")
    return G.Maximise(make(at=g.at, direction=g.direction, **of), weight=g.maximise, **kw)


def _posture(arm, p: Posture, where):
    from .posture import solve_posture

    if (p.q_deg is None) == (p.hand_m is None):
        raise ModelFileError(f"{where}: give q_deg (deg per joint) or hand_m (x, z in m), one of them")
    if p.q_deg is not None:
        unknown = sorted(set(p.q_deg) - set(arm.joints)) + sorted(set(arm.joints) - set(p.q_deg))
        if unknown:
            raise ModelFileError(f"{where}: q_deg must name every joint {arm.joints} once; got {sorted(p.q_deg)}")
        return solve_posture(arm, {j: math.radians(v) for j, v in p.q_deg.items()}, stiffness=p.stiffness)
    return solve_posture(arm, hand=(p.hand_m["x"], p.hand_m["z"]), stiffness=p.stiffness)


def build(spec: OCPFile, where: str = "problem", arm=None):
    """The arm, the problem (:class:`~armocp.ocp.arm_problem.ArmProblem` on the final mesh),
    the start and guess postures and the guess function of a validated file.  ``arm``: the
    file's arm already built (e.g. one a sweep worker reuses), instead of a new one."""
    from ..arm import VirtualArm
    from .arm_problem import ArmProblem

    arm = arm if arm is not None else VirtualArm(spec.arm.config, smooth=spec.arm.smooth)
    start = _posture(arm, spec.start, f"{where} [start]")
    guess = _posture(arm, spec.guess.posture, f"{where} [guess.posture]") if spec.guess.posture else start
    patterns = {"start": start, "guess": guess}
    goals = [_goal(g, arm, patterns, f"{where} [[goal]] {i + 1}") for i, g in enumerate(spec.goal)]
    names = [g.name for g in goals]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ModelFileError(f"{where}: two goals named {dup}; give each a distinct name = \"...\"")
    pr = spec.problem
    x_start = start.state()
    if spec.start.perturbation_deg:
        dq = spec.start.perturbation_deg
        unknown = sorted(set(dq) - set(arm.joints))
        if unknown:
            raise ModelFileError(f"{where} [start]: perturbation_deg names unknown joint(s) {unknown}; "
                                 f"joints: {arm.joints}")
        q0 = start.q + np.radians([dq.get(j, 0.0) for j in arm.joints])
        a = np.clip(start.alpha, 0, 1)
        x_start = arm.steady_state(q0, a, start.gamma, start.gamma)
    prob = ArmProblem(arm, pr.T, pr.N, goals, start=x_start, degree=pr.degree, scheme=pr.scheme)
    x0 = prob.x0
    alpha = np.clip(guess.alpha, 0, 1)
    u_guess = np.array([alpha[arm.muscles.index(n.split(".", 1)[1])] if n.startswith("alpha.") else 0.3
                        for n in prob.ode.u_names])
    if spec.guess.kind == "simulated":
        def initial_guess(c):
            return c.guess_simulated(x0, u_guess)
    else:
        def initial_guess(c):
            return c.guess_constant(x0, u_guess)
    return arm, prob, {"start": start, "guess": guess}, initial_guess


def run_ocp(path, out, progress: bool = True) -> list:
    """Solve a problem file staged (coarse first), with a progress line per stage on stderr;
    write the solution (:meth:`~armocp.ocp.solution.Solution.save`) and its figure into
    ``out``.  A failed solve writes ``solution_partial.*`` and raises the SolverError."""
    from ..figures.ocp import draw_solution
    from .recipes import REACH_FIRST_IPOPT, REACH_RETRY_IPOPT, solve_staged

    spec = read_ocp(path)
    arm, prob, postures, initial_guess = build(spec, str(path))
    pr, sv = spec.problem, spec.solver

    def report(stage):
        if progress:
            flag = " (retried with a larger barrier parameter)" if stage.get("retried") else ""
            print(f"armocp ocp: N = {stage['N']}: {stage['status']}, {stage['iterations']} iterations, "
                  f"{stage['time_s']:.1f} s, objective {stage['objective']:.5g}{flag}", file=sys.stderr, flush=True)

    out = Path(out)
    try:
        _, sol = solve_staged(prob.remesh, {}, pr.N, coarse=pr.coarse, guess=initial_guess,
                              first_ipopt=REACH_FIRST_IPOPT if sv.first == "monotone" else None,
                              retry_ipopt=REACH_RETRY_IPOPT if sv.retry else None, ipopt=dict(sv.ipopt),
                              progress=report)
    except SolverError as exc:
        partial = getattr(exc, "result", None)
        if partial is not None:
            partial.save(out, stem="solution_partial")
        raise
    paths = sol.save(out)
    paths += draw_solution(sol, out, title=spec.title)
    return paths
