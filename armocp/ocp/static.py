"""The static (equilibrium) problem of the arm, composed of the same goals as a dynamic one.

:class:`StaticProblem` looks for one constant control vector u (the drives ``alpha.<m>``,
and with ``gamma=True`` the fusimotor drives) holding the arm at rest in a settled
equilibrium:

    variables   u (the arm ODE's controls, within their bounds), Lce (n_muscles, L0, in
                [0.3, 1.6]), q (nq, rad, in the joint ranges)
    subject to  F_T,i(Lce_i, Lmt_i(q)) - F_fa,i(alpha_i, Lce_i) = 0   force balance (F0 units)
                R(q)^T F_T + tau_limit(q) = 0                        torque balance (N m)
                the goals used as constraints
    minimise    the goals used as costs

(the balances are those of :mod:`armocp.stiffness`, as in :mod:`armocp.ocp.posture`).  The
goals see the settled state built from (q, u, Lce) -- joints at rest, every muscle's filters
settled (``Muscle.settled_state``), every spindle settled at its fascicle length and drives
-- through the same interface as on a dynamic problem, in the names of the arm's ODE
(:func:`~armocp.ocp.ode.arm_ode`): a joint target, a hand target, the stiffness goals, an
afferent band or tracking, effort and deviation.  There is one time: ``at`` and ``over`` are
accepted and all mean the equilibrium, and an integral over time is its integrand (effort
sum_m w_m alpha_m^p, per s).  Goals that need a trajectory (periodicity, settling, a free
duration, at rest) are refused.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..errors import ParameterError, SolverError, UnknownNameError
from ..stiffness import static_model, static_state
from .arm_problem import needs_spindles
from .goals import AtRest, Goal, MinimumTime, Periodic, Settled, evaluate_goals
from .ode import GAMMA_FIXED, LCE_BOUNDS, arm_ode
from .solvers import load_ipopt
from .transcription import Points, SUCCESS_TOL

__all__ = ["StaticProblem", "StaticSolution"]

IPOPT_STATIC = {"tol": 1e-9, "constr_viol_tol": 1e-11, "max_iter": 500, "print_level": 0, "linear_solver": "mumps",
                "sb": "yes"}
#: goals that need a trajectory
TRAJECTORY_GOALS = (Periodic, Settled, MinimumTime, AtRest)


class StaticPoints(Points):
    """What a goal sees of a static problem: the one settled state and control vector at
    every "time" (module docstring)."""

    def __init__(self, prob, x, u, P):
        self.prob, self.ode, self._x, self._u, self._P = prob, prob.ode, x, u, P
        self.N, self.d, self.T, self.h = 1, 1, 1.0, 1.0
        self.t = np.array([0.0, 1.0])
        self._y = {}

    def x(self, k):
        return self._x

    def u(self, k):
        return self._u

    def k_at(self, at) -> int:
        if not (at in ("initial", "final") or isinstance(at, (int, float))):
            raise ParameterError(f"time {at!r}; expected 'initial', 'final' or a number")
        return 0

    def ks_over(self, over):
        return [0]

    def duration(self):
        raise ParameterError("a static problem has no duration")

    def dt(self, k=None):
        return 1.0

    def integral_states(self, fn):
        return fn(self._x, self._u)


class StaticSolution:
    """A solved (or flagged) static problem: ``q`` (rad), ``alpha`` (-), ``lce_norm`` (L0),
    ``u`` (the ODE's controls), ``x`` (the settled state in the ODE's names), ``sol[name]``
    (a state, control or output), ``goals`` {name: value}, ``status``, ``success``,
    ``iterations``, ``time_s``, ``objective``, ``violations``."""

    def __init__(self, problem, w, *, status, success, iterations, time_s, objective, goal_values, violations):
        self.problem = problem
        parts = [np.asarray(v).ravel() for v in problem._split(w)]
        self.u, self.lce_norm, self.q, self.x = parts
        arm = problem.arm
        self.alpha = self.u[[problem.ode.u_names.index(f"alpha.{m}") for m in arm.muscles]]
        self.status, self.success, self.iterations, self.time_s = status, success, iterations, time_s
        self.objective, self.goals, self.violations, self.w = objective, goal_values, violations, w

    def __getitem__(self, name: str) -> float:
        ode = self.problem.ode
        kind = ode.kind(name)
        if kind == "state":
            return float(self.x[ode.x_names.index(name)])
        if kind == "control":
            return float(self.u[ode.u_names.index(name)])
        return float(np.asarray(ode.outputs(self.x, self.u)).ravel()[ode.y_names.index(name)])


class StaticProblem:
    """The static problem of an arm from goals (module docstring).

    ``StaticProblem(arm, goals, gamma=False, spindles=None, bounds=None, ipopt=None)``:
    ``gamma``: the fusimotor drives are controls (else held at 0.3); ``spindles=None``: the
    spindles' settled states are included when a goal names an afferent; ``bounds``:
    {name: (lower, upper)} on controls or states (e.g. ``"elbow.q"``, ``"BS.Lce"``).  Built
    once, solved with :meth:`solve`."""

    def __init__(self, arm, goals=(), *, gamma: bool = False, spindles: bool | None = None, bounds=None,
                 ipopt: dict | None = None):
        if arm.massless:
            raise ParameterError("the static problem is built for the mass-model arm (VirtualArm(massless=False))")
        goals = list(goals)
        spindles = needs_spindles(goals) if spindles is None else spindles
        self.arm, self.ode = arm, arm_ode(arm, spindles=spindles, gamma=gamma)
        self.goals: list[Goal] = []
        for g in goals:
            if not isinstance(g, Goal):
                raise ParameterError(f"{g!r} is not a goal (armocp.ocp.goals)")
            if isinstance(g, TRAJECTORY_GOALS):
                raise ParameterError(f"goal {g.name!r} ({type(g).__name__}) needs a trajectory; a static problem is "
                                     "at rest and settled by construction")
            if any(h.name == g.name for h in self.goals):
                raise ParameterError(f"two goals named {g.name!r}; give one a name=")
            self.goals.append(g)
        self._build(dict(bounds or {}), dict(IPOPT_STATIC, **(ipopt or {})))

    def _settled_state(self, q, u, lce):
        """The ODE's state at rest and settled, from q (rad), the controls and Lce (L0)."""
        arm, ode = self.arm, self.ode
        x = [None] * arm.nx
        for j in range(arm.nq):
            x[j], x[arm.nq + j] = q[j], 0.0 * q[j]
        for i, m in enumerate(arm.muscles):
            mus = arm.muscle[m]
            alpha = u[ode.u_names.index(f"alpha.{m}")]
            settled = ca.vertsplit(mus.settled_state(alpha, mus.L0 * lce[i]))
            for k, v in zip(range(arm.nx)[arm.layout.muscle_states(m)], settled):
                x[k] = v
            gs, gd = ((u[ode.u_names.index(f"gamma_{kind}.{m}")] if f"gamma_{kind}.{m}" in ode.u_names
                       else GAMMA_FIXED) for kind in ("stat", "dyn"))
            sp = arm.spindle.settled_state_fun(ca.vertcat(lce[i], gs, gd))
            for k, v in zip(range(arm.nx)[arm.layout.spindle_states(m)], ca.vertsplit(sp)):
                x[k] = v
        return ca.vertcat(*[x[k] for k in ode.full_index])

    def _build(self, bounds, ipopt):
        arm, ode = self.arm, self.ode
        nq, nm = arm.nq, len(arm.muscles)
        u, lce, q = ca.SX.sym("u", ode.nu), ca.SX.sym("lce", nm), ca.SX.sym("q", nq)
        alpha = ca.vertcat(*[u[ode.u_names.index(f"alpha.{m}")] for m in arm.muscles])
        e = static_model(arm).expressions(q, alpha, lce)
        x = self._settled_state(q, u, lce)
        pts = StaticPoints(self, x, u, ca.SX(0, 1))
        rows, lbg, ubg = [e["r"], e["tau"]], [np.zeros(nm + nq)], [np.zeros(nm + nq)]
        self.row_groups = [("force balance", np.arange(nm)), ("torque balance", np.arange(nm, nm + nq))]
        terms = evaluate_goals(self.goals, pts, first_row=nm + nq)
        costs, values = terms.costs, terms.values
        rows += terms.rows
        lbg += terms.lower
        ubg += terms.upper
        self.row_groups += terms.groups
        lbw = np.concatenate([ode.u_lower, np.full(nm, LCE_BOUNDS[0]), arm.skeleton.lower])
        ubw = np.concatenate([ode.u_upper, np.full(nm, LCE_BOUNDS[1]), arm.skeleton.upper])
        names = list(ode.u_names) + [f"{m}.Lce" for m in arm.muscles] + [f"{j}.q" for j in arm.joints]
        for name, (lo, hi) in bounds.items():
            if name not in names:
                raise UnknownNameError(f"bound on {name!r}: a static problem bounds its controls "
                                       f"{ode.u_names[:4]} ..., fascicle lengths (<m>.Lce) and joint angles (<joint>.q)")
            i = names.index(name)
            lbw[i] = -np.inf if lo is None else lo
            ubw[i] = np.inf if hi is None else hi
        w = ca.vertcat(u, lce, q)
        g = ca.vertcat(*rows)
        f = sum(costs) if costs else ca.SX(0)
        self.lbw, self.ubw, self.lbg, self.ubg = lbw, ubw, np.concatenate(lbg), np.concatenate(ubg)
        load_ipopt()
        self.solver = ca.nlpsol("static", "ipopt", {"x": w, "f": f, "g": g},
                                {"ipopt": ipopt, "print_time": False, "oracle_options": {"cse": True}})
        self._g = ca.Function("g", [w], [g])
        self._split = ca.Function("split", [w], [u, lce, q, x])
        self._goal_names = list(values)
        self._goal_values = ca.Function("goals", [w], [values[n] for n in self._goal_names]) if values else None

    def guess(self, q0, u0=None) -> np.ndarray:
        """w0 at joint angles q0 (rad): controls ``u0`` (default: alpha 0.3, gammas 0.3),
        fascicles settled there (a root solve per muscle)."""
        arm, ode = self.arm, self.ode
        q0 = np.clip(np.asarray(q0, float).ravel(), arm.skeleton.lower, arm.skeleton.upper)
        u0 = np.full(ode.nu, 0.3) if u0 is None else np.asarray(u0, float).ravel()
        u0 = np.clip(u0, self.lbw[:ode.nu], self.ubw[:ode.nu])
        alpha = u0[[ode.u_names.index(f"alpha.{m}") for m in arm.muscles]]
        return np.concatenate([u0, static_state(arm, q0, np.clip(alpha, 0, 1)), q0])

    def solve(self, q0=None, *, w0=None) -> StaticSolution:
        """Solve from ``w0``, or from :meth:`guess` at ``q0`` (rad; default the middle of the
        joint ranges).  Raises :class:`~armocp.errors.SolverError` (with ``.result``) naming
        IPOPT's status and the most violated constraint group unless it succeeds."""
        if w0 is None:
            sk = self.arm.skeleton
            w0 = self.guess(0.5 * (sk.lower + sk.upper) if q0 is None else q0)
        t0 = time.perf_counter()
        out = self.solver(x0=w0, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(out["x"]).ravel()
        gv = np.asarray(self._g(w)).ravel()
        viol = np.maximum(self.lbg - gv, gv - self.ubg)
        worst = {name: float(viol[rows].max()) for name, rows in self.row_groups if rows.size}
        status = st.get("return_status", "unknown")
        success = bool(st.get("success", False)) and max(worst.values()) <= SUCCESS_TOL
        values = {}
        if self._goal_values is not None:
            vals = self._goal_values(w)
            for name, v in zip(self._goal_names, vals if isinstance(vals, (list, tuple)) else [vals]):
                v = np.asarray(v).ravel()
                values[name] = float(v[0]) if v.size == 1 else v
        res = StaticSolution(self, w, status=status, success=success, iterations=int(st.get("iter_count", -1)),
                             time_s=elapsed, objective=float(out["f"]), goal_values=values,
                             violations={n: v for n, v in worst.items() if v > SUCCESS_TOL})
        if not success:
            name = max(worst, key=worst.get)
            err = SolverError(f"static problem not solved: IPOPT status {status!r} after {res.iterations} iterations; "
                              f"largest violated constraint group: {name} ({worst[name]:.3g})")
            err.result = res
            raise err
        return res
