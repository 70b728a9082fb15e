"""The arm's optimal-control recipes as compositions of goals on the generic transcription.

:class:`Collocation` is the arm's ODE on a mesh with the goals of a point-to-point problem:
``InitialState`` (the whole state, a parameter ``x0``), the final joint angles and speeds
(parameters ``q_final``, ``qdot_final``) and ``Effort`` or ``Deviation`` from a reference
pattern (parameter ``alpha_ref``).  :func:`hold_problem` and :func:`reach_problem` solve it
staged: on a coarse mesh (10 intervals) first from a guess that satisfies the dynamics (the arm
simulated under a static pattern), then refined from the coarse plan re-simulated on the
finer mesh, a warm start (:func:`refine`): the slow search for the burst-coast-brake pattern
of the least-effort reach runs on the small NLP, whose iterations are much cheaper.  The reach's
first solve uses IPOPT's monotone barrier update and keeps the guess in place
(:data:`REACH_FIRST_IPOPT`), the hold and the refinements the adaptive update
(:data:`~armocp.ocp.transcription.IPOPT_DEFAULTS`, :data:`REFINE_IPOPT`), capped on
every staged refinement (:data:`STAGED_REFINE_IPOPT`).  On fine meshes
the reach gets one pass of mesh refinement by local error (:func:`refine_mesh`,
:mod:`armocp.ocp.mesh`) when the plan re-simulates more than 1 mm off: the intervals with the
largest local errors (in the reaches, where a muscle's activation filter switches from rise
to fall) are halved.

Transcription (:mod:`armocp.ocp.transcription`): Radau IIA of degree 2 by default (third
order: re-simulated plans follow the integrator closely; degree 1 is far less accurate and
degree 3 is much harder for IPOPT).  States: joints and muscles; the
spindles and GTOs observe the muscles without acting on the mechanics and are left out (checked
symbolically); the afferents come from re-simulation.  Smoothness: IPOPT needs the smooth arm
(``VirtualArm(..., smooth=k)``): at the posture problems' sharpness (k = 100) the switches are
too sharp for IPOPT even on a single muscle's force-change problem; :data:`SHARPNESS` = 20 is
the sharpness these problems are posed and re-simulated with.  Measurements (iterations, times, accuracy):
``docs/performance.md``.
"""

from __future__ import annotations

import math

import numpy as np

from .. import interrupts
from ..errors import ParameterError, SolverError
from .arm_problem import ArmProblem, ArmSolution
from .goals import Deviation, Effort, InitialState, StateAt
from .mesh import local_errors, split_mesh
from .ode import STATE_BOUNDS, arm_ode
from .posture import PostureSolution
from .transcription import IPOPT_DEFAULTS

__all__ = ["Collocation", "OCPSolution", "hold_problem", "reach_problem", "refine", "refine_mesh", "stage_meshes",
           "SHARPNESS", "MESH_TOL", "MESH_MAX_SPLITS", "MESH_PARTS", "MESH_PASS_FROM", "MESH_HAND_TOL",
           "REACH_FIRST_IPOPT", "REACH_RETRY_IPOPT", "REFINE_IPOPT", "STAGED_REFINE_IPOPT", "REFINE_MUMPS", "REFINE_RATIO",
           "STATE_BOUNDS", "IPOPT_DEFAULTS", "solve_staged"]

#: sharpness of the smoothed switches the collocation problems are posed with (see above)
SHARPNESS = 20.0
#: IPOPT options of the first (coarse or direct) solve of :func:`reach_problem`: the
#: monotone (Fiacco-McCormick) barrier update, IPOPT's own default, instead of the adaptive
#: one -- the reach starts far from its optimum -- and the guess kept where it is (a small
#: bound push: the simulated guess satisfies the dynamics, and pushing its zero drives off
#: their bound breaks that).  The hold starts near its optimum and keeps the adaptive update,
#: which is faster there.  Measurements: docs/performance.md.
REACH_FIRST_IPOPT = {"mu_strategy": "monotone", "bound_push": 1e-8, "bound_frac": 1e-8}
#: MUMPS's workspace on the fine meshes: 20 % above its estimate (``mumps_mem_percent``;
#: IPOPT's default, 1000 %, makes it 11 times the estimate): a block above glibc's largest
#: mmap threshold (32 MB) is mapped afresh, and its pages zeroed again by the kernel, at
#: every factorisation.  A workspace found too small is enlarged by IPOPT and the
#: factorisation redone.  (Not on the first, coarse solve: with two BLAS threads the changed
#: memory layout changes its rounding, and its path is sensitive to that.)  Measurements:
#: docs/performance.md.
REFINE_MUMPS = {"mumps_mem_percent": 20}
#: IPOPT options of :func:`refine`, per kind of guess: IPOPT's warm start (the point kept
#: where it is, bound multipliers pushed to at least the value, a small barrier parameter);
#: the values are those that took the fewest iterations for each kind of guess
#: (measurements: docs/performance.md); and :data:`REFINE_MUMPS`.
REFINE_IPOPT = {
    "resimulated": {"warm_start_init_point": "yes", "mu_init": 1e-3, "warm_start_bound_push": 1e-3,
                    "warm_start_mult_bound_push": 1e-3, **REFINE_MUMPS},
    "interpolated": {"warm_start_init_point": "yes", "mu_init": 1e-2, "warm_start_bound_push": 1e-2,
                     "warm_start_mult_bound_push": 1e-2, **REFINE_MUMPS},
}




class OCPSolution(ArmSolution):
    """A solution of :class:`Collocation`: an :class:`~armocp.ocp.arm_problem.ArmSolution`
    whose ``problem`` gives its parameters (``x0``, ``q_final`` rad, ``qdot_final`` rad/s,
    ``alpha_ref``)."""

    @property
    def problem(self) -> dict:
        c = self.problem_object
        return {q.name: self.p[q.offset:q.offset + q.n] for q in c.params} | (
            {"alpha_ref": None} if c.objective == "effort" else {})


class Collocation(ArmProblem):
    """The arm from a given state to final joint angles and speeds in T s, least effort or
    least deviation from a reference pattern (module docstring).

    ``Collocation(arm, N, T, degree=2, scheme="radau", objective="effort", ipopt=None,
    compiled=True, solver="ipopt")`` (``solver``: the NLP solver, on every mesh).  The NLP is built once; :meth:`solve` takes the initial state, the
    target posture and (for ``"deviation"``) the reference pattern as parameters."""

    solution_class = OCPSolution

    def __init__(self, arm, N: int, T: float, degree: int = 2, scheme: str = "radau", objective: str = "effort",
                 ipopt: dict | None = None, compiled: bool = True, mesh=None, solver: str = "ipopt"):
        if arm.massless:
            raise ParameterError("collocation is built for the mass-model arm (VirtualArm(massless=False))")
        if objective not in ("effort", "deviation"):
            raise ParameterError(f"objective {objective!r}; expected 'effort' or 'deviation'")
        self.objective = objective
        super().__init__(arm, T, N, degree=degree, scheme=scheme, ipopt=ipopt, compiled=compiled, spindles=False,
                         mesh=mesh, solver=solver)
        ode = self.ode
        x0, qf = self.parameter("x0", ode.nx), self.parameter("q_final", arm.nq)
        vf, aref = self.parameter("qdot_final", arm.nq), self.parameter("alpha_ref", len(arm.muscles))
        self.add(InitialState(x0))
        self.add(StateAt(qf, ode.positions, name="final joint angles (rad)"))
        self.add(StateAt(vf, ode.speeds, name="final joint speeds (rad/s)"))
        self.add(Effort() if objective == "effort" else Deviation(aref))
        self.build()
        self.x_names, self.nx, self.nm = list(ode.x_names), ode.nx, len(arm.muscles)

    def remesh(self, N, ipopt=None, mesh=None):
        return Collocation(self.arm, N, self.T, degree=self.d, scheme=self.scheme, objective=self.objective,
                           ipopt=ipopt, compiled=self.compiled, mesh=mesh, solver=self.solver_name)

    @property
    def groups(self):
        """(name, rows) of each constraint group."""
        return self.row_groups

    @property
    def group_sizes(self):
        return [rows.size for _, rows in self.row_groups]

    def unpack(self, w, x0):
        """States at the mesh (nx x N+1) and collocation points (nx x N*d) and drives
        (n_muscles x N) of an NLP vector ``w`` whose initial state is ``x0``."""
        if np.size(x0) == self.n_params:
            return super().unpack(w, x0)
        return super().unpack(w, np.concatenate([np.asarray(x0, float).ravel(),
                                                 np.zeros(self.n_params - self.nx)]))

    def solve(self, x0, q_final=None, qdot_final=None, *, alpha_ref=None, w0=None, lam0=None, **kw):
        """From the state ``x0`` to joint angles ``q_final`` (rad) with speeds ``qdot_final``
        (rad/s, default at rest) at T; ``alpha_ref``: the reference of ``"deviation"``.
        ``w0``: initial guess (default: x0 and alpha_ref or 0.3 held constant); ``lam0``:
        initial multipliers (lam_x, lam_g).  A full parameter vector may be given as ``x0``
        alone.  Raises SolverError (with ``.result``) unless IPOPT succeeds."""
        arm = self.arm
        if q_final is None and np.size(x0) == self.n_params:
            return super().solve(np.asarray(x0, float), w0=w0, lam0=lam0, **kw)
        x0 = np.asarray(x0, float).ravel()
        if x0.shape != (self.nx,) or not np.all(np.isfinite(x0)):
            raise ParameterError(f"x0 has {x0.size} values (or non-finite ones); expected {self.nx} finite values "
                                 f"in the order of Collocation.x_names")
        qf = np.asarray(q_final, float).ravel()
        vf = np.zeros(arm.nq) if qdot_final is None else np.asarray(qdot_final, float).ravel()
        for what, v in (("q_final (rad)", qf), ("qdot_final (rad/s)", vf)):
            if v.shape != (arm.nq,) or not np.all(np.isfinite(v)):
                raise ParameterError(f"{what} = {v.tolist()}; expected {arm.nq} finite values for {arm.joints}")
        bad = (qf < arm.skeleton.lower) | (qf > arm.skeleton.upper)
        if bad.any():
            j = int(np.argmax(bad))
            raise ParameterError(f"final {arm.joints[j]} angle {math.degrees(qf[j]):.1f} deg is outside the joint range "
                                 f"[{math.degrees(arm.skeleton.lower[j]):.1f}, {math.degrees(arm.skeleton.upper[j]):.1f}] deg")
        if self.objective == "deviation" and alpha_ref is None:
            raise ParameterError("the 'deviation' objective needs alpha_ref (one drive in [0, 1] per muscle)")
        aref = np.zeros(self.nm) if alpha_ref is None else np.asarray(alpha_ref, float).ravel()
        if aref.shape != (self.nm,) or not np.all((aref >= 0) & (aref <= 1)):
            raise ParameterError(f"alpha_ref = {aref.tolist()}; expected {self.nm} values in [0, 1] for {arm.muscles}")
        if w0 is None:
            w0 = self.guess_constant(x0, aref if alpha_ref is not None else np.full(self.nm, 0.3))
        p = np.concatenate([x0, qf, vf, aref])
        return super().solve(p, w0=w0, lam0=lam0, **kw)


def refine(sol, N: int, *, guess: str = "resimulated", ipopt: dict | None = None):
    """Mesh refinement: the problem of ``sol`` again on ``N`` intervals (same arm, duration,
    degree, scheme, goals and parameters), warm-started (IPOPT options
    :data:`REFINE_IPOPT`) from ``sol``:

    - ``"resimulated"`` (default): ``sol``'s drives re-simulated on the new mesh
      (:meth:`~armocp.ocp.arm_problem.ArmProblem.guess_resimulated`) -- the dynamics hold,
      the final conditions are off by ``sol``'s discretisation error; the multipliers start
      from zero;
    - ``"interpolated"``: ``sol``'s collocation polynomials
      (:meth:`~armocp.ocp.arm_problem.ArmProblem.guess_from`) with its multipliers rescaled to
      the new mesh (:meth:`~armocp.ocp.arm_problem.ArmProblem.multipliers_from`).

    The re-simulated guess converges in fewer iterations (measurements:
    ``docs/performance.md``).  ``ipopt``: options for the new solve (they override
    REFINE_IPOPT).  The result's ``stages`` list ``sol``'s stages and then this solve.  Returns (problem, solution); a
    failed solve raises SolverError with ``.result``."""
    if not isinstance(sol, ArmSolution):
        raise ParameterError(f"refine needs an OCPSolution, got {type(sol).__name__}")
    if guess not in REFINE_IPOPT:
        raise ParameterError(f"guess {guess!r}; expected one of {sorted(REFINE_IPOPT)}")
    old = sol.colloc
    c = old.remesh(N, ipopt=dict(REFINE_IPOPT[guess], **(ipopt or {})))
    if guess == "resimulated":
        w0, lam0 = c.guess_resimulated(sol), None
    else:
        w0, lam0 = c.guess_from(sol), c.multipliers_from(sol)
    return c, _solve_after(sol, c, w0, lam0)


def _solve_after(sol, c, w0, lam0=None, split=None):
    """``c`` solved from ``w0`` (and multipliers ``lam0``) with ``sol``'s parameters, its
    stages listed after ``sol``'s (the new stage marked with the ``split`` intervals when
    given); a failed solve's SolverError carries the same stage list on its ``.result``."""
    def chain(res):
        if split is not None:
            res.stages[-1]["split"] = split
        res.stages = list(sol.stages) + res.stages
        return res

    try:
        return chain(c.solve(sol.p, w0=w0, lam0=lam0))
    except SolverError as exc:
        chain(exc.result)
        raise


#: the local-error refinement (:func:`refine_mesh`): an interval whose largest local error
#: exceeds MESH_TOL of a state's range over the plan is split into MESH_PARTS equal ones,
#: the MESH_MAX_SPLITS worst at most (measurements: docs/performance.md)
MESH_TOL = 0.01
MESH_MAX_SPLITS = 2
MESH_PARTS = 2
#: :func:`reach_problem` makes the local-error pass on meshes of MESH_PASS_FROM intervals and
#: more when the plan's hand path re-simulated with the whole arm is more than
#: MESH_HAND_TOL (m) off: on such meshes the smooth parts' discretisation error is well below
#: 1 mm (the reaches between the test postures), and what remains is the kink of an
#: activation filter's rise/fall switch; on coarser meshes the smooth parts' error dominates
#: (up to ~9 mm at 25 intervals), which splitting a few intervals does not change
#: (measurements: docs/performance.md)
MESH_PASS_FROM = 100
MESH_HAND_TOL = 1e-3


def refine_mesh(sol, *, tol: float = MESH_TOL, max_splits: int | None = MESH_MAX_SPLITS, parts: int = MESH_PARTS,
                ipopt: dict | None = None):
    """One pass of mesh refinement by local error (:mod:`armocp.ocp.mesh`; Betts 2010,
    Sec. 4.7): the intervals of ``sol``'s plan whose local error exceeds ``tol`` (the
    ``max_splits`` worst at most) are split into ``parts`` equal ones and the problem solved
    again on that mesh, warm-started from ``sol`` re-simulated on it (:data:`REFINE_IPOPT`;
    ``ipopt`` overrides).  With no interval above ``tol`` it returns ``sol``'s own problem and
    ``sol``.  The result's ``stages`` list ``sol``'s and then this solve (with ``"split"``:
    the split intervals of the previous mesh).  Returns (problem, solution); a failed solve
    raises SolverError with ``.result``."""
    if not isinstance(sol, ArmSolution):
        raise ParameterError(f"refine_mesh needs an OCPSolution, got {type(sol).__name__}")
    old = sol.colloc
    frac, split = split_mesh(old, local_errors(sol), tol, max_splits, parts)
    if not split:
        return old, sol
    c = old.remesh(frac.size, ipopt=dict(REFINE_IPOPT["resimulated"], **(ipopt or {})), mesh=frac)
    return c, _solve_after(sol, c, c.guess_resimulated(sol), split=split)


def _check_static(sol, what):
    if not isinstance(sol, PostureSolution):
        raise ParameterError(f"{what} must be a PostureSolution (armocp.solve_posture), got {type(sol).__name__}")


#: largest ratio of intervals between a mesh and the next finer one in the staged solves:
#: refining through intermediate meshes takes fewer iterations and less time than one large
#: step (measurements: docs/performance.md)
REFINE_RATIO = 5


def stage_meshes(coarse, N) -> list:
    """The meshes (intervals) of a staged solve: ``coarse`` first if it is below N, then at
    most :data:`REFINE_RATIO` times finer per stage up to N; e.g. (10, 100) -> [10, 50, 100]."""
    if coarse is not None and (isinstance(coarse, bool) or not isinstance(coarse, int) or coarse < 2):
        raise ParameterError(f"coarse = {coarse!r} intervals; expected None or an integer >= 2")
    meshes = [coarse if coarse is not None and coarse < N else N]
    while meshes[-1] < N:
        meshes.append(min(N, REFINE_RATIO * meshes[-1]))
    return meshes


#: IPOPT options added to every staged refinement of :func:`hold_problem` and
#: :func:`reach_problem` (10 -> 50 -> 100; not the reach's local-error mesh pass, which solves
#: with :data:`REFINE_IPOPT`): the adaptive barrier update capped at mu = 1e-4 (``mu_max``).  From a plan re-simulated
#: on the finer mesh, the iterates start near the fine optimum; the uncapped oracle raised the
#: barrier parameter to ~10^-3.6 on some reaches and the iterates wandered there for dozens of
#: iterations (the effort rising by a quarter and falling again) before the optimum.  Capped,
#: most refinements of the reaches and holds measured took fewer iterations (the 50 -> 100
#: refinements of seven reaches 295 against 381), mostly to the same optimum (measurements:
#: docs/performance.md).
STAGED_REFINE_IPOPT = {"mu_max": 1e-4}
#: retry policy of :func:`reach_problem`'s first solve: if it has not succeeded within
#: :data:`REACH_FIRST_MAX_ITER` iterations it is repeated from the same guess with these
#: options added (a larger initial barrier parameter): the large reach from the compliant
#: posture (C -> A of problems/stiffness_ladder.toml) needs it, the other reaches between the
#: test postures solve without it (measurements: docs/performance.md).
REACH_RETRY_IPOPT = {"mu_init": 1e-3}
#: the first solve's iteration cap under the retry policy: above the most iterations a first
#: solve that succeeds has taken, and no higher, because a stalled attempt's iterations are the
#: expensive ones (measurements: docs/performance.md)
REACH_FIRST_MAX_ITER = 200


def solve_staged(make, params, N, *, coarse=10, guess=None, first_ipopt=None, retry_ipopt=None, ipopt=None,
                 refine_ipopt=None, progress=None):
    """A problem solved on the first of :func:`stage_meshes` and refined through the others.

    ``make(n, ipopt)``: the problem on n intervals with those IPOPT options (e.g.
    ``problem.remesh``); ``params``: its parameter values; ``guess(problem)``: the first
    solve's initial guess.  ``first_ipopt``: options of the first solve; ``retry_ipopt``:
    if given, a first solve that fails within :data:`REACH_FIRST_MAX_ITER` iterations is
    repeated with these options added (the failed attempt stays in ``stages``);
    ``refine_ipopt``: options of every refinement (e.g. :data:`STAGED_REFINE_IPOPT`), over
    :data:`REFINE_IPOPT`; ``ipopt``: the user's options, over all of them, on every mesh.
    ``progress(stage)``: called after each solve with its stage dict.  Returns (problem,
    solution)."""
    first, *finer = stage_meshes(coarse, N)
    user = dict(ipopt or {})
    first_opts = dict(first_ipopt or {})
    attempts = [{**first_opts, **user}]
    if retry_ipopt:
        attempts = [{**first_opts, "max_iter": REACH_FIRST_MAX_ITER, **user}, {**first_opts, **retry_ipopt, **user}]
    failed = []
    for k, opts in enumerate(attempts):
        c = make(first, opts)
        try:
            sol = c.solve(params, w0=guess(c) if guess else None)
            break
        except SolverError as exc:
            for st in exc.result.stages:
                st["retried"] = k < len(attempts) - 1
            failed += exc.result.stages
            if progress:
                progress(exc.result.stages[-1])
            if k == len(attempts) - 1:
                exc.result.stages = failed
                raise
    sol.stages = failed + sol.stages
    if progress:
        progress(sol.stages[-1])
    for n in finer:
        # a safe point (armocp.interrupts): Ctrl-C or SIGTERM stops here, between the stages
        interrupts.checkpoint(f"after the {sol.stages[-1]['N']}-interval stage")
        c, sol = refine(sol, n, ipopt={**(refine_ipopt or {}), **user})
        if progress:
            progress(sol.stages[-1])
    return c, sol


def _collocation_maker(arm, T, objective, kw):
    opts = {k: v for k, v in kw.items() if k != "ipopt"}
    return lambda n, ipopt: Collocation(arm, n, T, objective=objective, ipopt=ipopt, **opts)


def hold_problem(sol: PostureSolution, T: float = 0.5, N: int = 50, dq=(0.035, -0.035), *,
                 objective: str = "deviation", guess: str = "simulated", coarse: int | None = 10, **kw):
    """(a) Hold the posture of a static solution for T s against an initial perturbation.

    The arm starts at rest at q + dq (rad) with every muscle settled there under the static
    pattern (as if the limb had just been displaced and held), and must be back at the
    posture, at rest, at T.  Objective ``"deviation"`` (default): the least extra drive
    over the static pattern, integral of sum (alpha - alpha_static)^2.  (In the supported
    arm a posture needs almost no drive, so the absolute least effort, ``"effort"``, is to
    let go and return passively -- a different question, and much harder for IPOPT from
    the static guess.)  Initial guess from the static solution: ``"simulated"`` (default),
    the arm released from the perturbed state under the static pattern (it settles back,
    the equilibrium being stable; it satisfies the dynamics, so IPOPT needs far fewer
    iterations from it), or ``"constant"``, the static state held for all t.  Solved on
    ``coarse`` intervals first (default 10; None or not below N: directly) and refined to N
    (:func:`refine`, at most :data:`REFINE_RATIO` times finer per stage), faster than the
    direct solve and to the same optimum (measurements: ``docs/performance.md``).  ``kw``:
    degree, scheme, ipopt, compiled of :class:`Collocation` (on every mesh).
    Returns (Collocation, OCPSolution)."""
    if guess not in ("simulated", "constant"):
        raise ParameterError(f"guess {guess!r}; expected 'simulated' or 'constant'")
    _check_static(sol, "sol")
    arm = sol.arm
    q0 = np.asarray(sol.q, float) + np.asarray(dq, float)
    lo, hi = arm.skeleton.lower, arm.skeleton.upper
    if np.any(q0 < lo) or np.any(q0 > hi):
        raise ParameterError(f"perturbed posture {np.degrees(q0).round(2).tolist()} deg is outside the joint ranges")
    alpha = np.clip(sol.alpha, 0, 1)
    x_start = arm.steady_state(q0, alpha, sol.gamma, sol.gamma)

    ode = arm_ode(arm)
    x0 = x_start[ode.full_index]
    params = np.concatenate([x0, sol.q, np.zeros(arm.nq), alpha])

    def start(c):
        return c.guess_simulated(x0, alpha) if guess == "simulated" else c.guess_constant(c.reduce(sol.state()), alpha)

    return solve_staged(_collocation_maker(arm, T, objective, kw), params, N, coarse=coarse, guess=start,
                        refine_ipopt=STAGED_REFINE_IPOPT, ipopt=kw.get("ipopt"))


def reach_problem(start: PostureSolution, end: PostureSolution, T: float = 0.8, N: int = 50, *,
                  objective: str = "effort", coarse: int | None = 10, mesh_pass: bool | None = None, **kw):
    """(b) Point-to-point reach from the equilibrium of ``start`` (the arm at rest, muscles
    settled under its pattern) to the posture of ``end``, at rest, in T s; least effort
    (integral of sum alpha^2) by default.

    Solved first on ``coarse`` intervals (default 10; None or not below N: directly) and
    then refined to N (:func:`refine`, at most :data:`REFINE_RATIO` times finer per stage,
    e.g. 10 -> 50 -> 100): the search for the burst-coast-brake pattern runs on
    the small NLP, with IPOPT's monotone barrier update and the guess kept in place
    (:data:`REACH_FIRST_IPOPT`; options
    in ``kw["ipopt"]`` override it, and the refinements' :data:`REFINE_IPOPT`); solving the
    fine mesh directly from the guess takes several times the iterations and can end in a
    higher local optimum (iterations and times: ``docs/performance.md``).  The least-effort reach has many local
    optima within a few per cent; which one the coarse solve finds changes with details
    as small as the guess's integration error.
    Initial guess: the arm simulated from the start under the end's static pattern
    (:meth:`Collocation.guess_simulated`; it heads for the end posture, the dynamics hold
    exactly, only the final conditions are off); a minimum-jerk joint path with the muscles
    settled along it does not satisfy the dynamics, and IPOPT did not converge from it.
    Retry policy: a first solve that has not succeeded within :data:`REACH_FIRST_MAX_ITER`
    iterations is repeated with :data:`REACH_RETRY_IPOPT` (mu_init 1e-3), which the large
    reach C -> A of the module's test postures needs.
    Mesh refinement: with ``mesh_pass`` (default: when N >= :data:`MESH_PASS_FROM` and the
    plan's hand path re-simulated with the whole arm is more than :data:`MESH_HAND_TOL` off;
    True: always; False: never) the plan on N intervals gets one pass of
    :func:`refine_mesh` (the intervals with the largest local errors halved, the problem
    solved again on that mesh): a muscle's activation filter
    that switches from its rise to its fall time constant inside an interval makes a kink
    that no polynomial follows, and the force error made there is carried through the
    coast; the result then has a few more than N intervals.
    ``kw``: degree, scheme, ipopt, compiled of :class:`Collocation` (on every mesh).  Returns
    (Collocation, OCPSolution); ``solution.stages`` lists the solves (a retried one flagged
    ``retried``)."""
    _check_static(start, "start")
    _check_static(end, "end")
    if start.arm is not end.arm:
        raise ParameterError("start and end must be static solutions of the same VirtualArm object")
    ref = np.clip(end.alpha, 0, 1) if objective == "deviation" else None
    x_start = start.state()
    arm = start.arm
    x0 = x_start[arm_ode(arm).full_index]
    params = np.concatenate([x0, end.q, np.zeros(arm.nq), np.zeros(len(arm.muscles)) if ref is None else ref])
    c, sol = solve_staged(_collocation_maker(arm, T, objective, kw), params, N, coarse=coarse,
                          guess=lambda c: c.guess_simulated(x0, end.alpha), first_ipopt=REACH_FIRST_IPOPT,
                          retry_ipopt=REACH_RETRY_IPOPT, refine_ipopt=STAGED_REFINE_IPOPT, ipopt=kw.get("ipopt"))
    if mesh_pass or mesh_pass is None and N >= MESH_PASS_FROM and sol.hand_error().max() > MESH_HAND_TOL:
        interrupts.checkpoint(f"after the {sol.stages[-1]['N']}-interval stage")
        c, sol = refine_mesh(sol, ipopt=kw.get("ipopt"))
    return c, sol
