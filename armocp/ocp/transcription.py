"""Direct collocation of any named ODE with goals and constraints (IPOPT, MUMPS).

:class:`DynamicProblem` transcribes ``x' = f(x, u)`` (an :class:`~armocp.ocp.ode.ODE`) on
``N`` equal intervals of [0, T]: on each a polynomial of degree ``d`` through the points of
``casadi.collocation_points(d, scheme)`` -- ``"radau"`` (Radau IIA, the default: stiffly
accurate and L-stable, for stiff ODEs such as the Virtual Muscle's fascicle-mass mode) or
``"legendre"`` (Gauss).  Controls are piecewise constant (a zero-order hold, as a forward
integrator applies them).  With Radau the last point of an interval is its end, so there are
no continuity rows, and an initial state given in full is not a variable at all.  The
decision vector is stage-ordered (:class:`~armocp.ocp.layout.Layout`), and so are the
constraints: interval by interval its collocation defects (and continuity), then the goals'
rows that involve no later stage's variables (:meth:`DynamicProblem._stage_order`): the
constraint Jacobian is block-banded, the form stage-wise solvers such as FATROP take.

A non-uniform mesh (``mesh=``: the intervals' fractions of T, e.g. from
:mod:`armocp.ocp.mesh`) gives each interval's rows and quadratures its own length.

Order: Radau IIA of degree d is of order 2d - 1 at the mesh points, Gauss-Legendre 2d, for
smooth solutions with smooth controls; with piecewise-constant controls a problem whose
optimal control is smooth converges at the order of the control's approximation (cost
O(h^2), tested on the double integrator and on a linear-quadratic problem against Riccati).

Each defect row of state i is divided by ``h * ode.defect_scale[i]``.  IPOPT gets the
constraint Jacobian and the Lagrangian Hessian assembled from one collocation point's
derivatives (:mod:`armocp.ocp.derivatives`; compiled to C once per machine when the ODE has a
``key``).  MUMPS runs with pivot tolerance 1e-2 (IPOPT's default 1e-6 misjudged the inertia
of the arm's KKT systems, which led to huge Hessian regularisation and stalls) and the
constraint block is always regularised (``perturb_always_cd``: fewer iterations on the arm's
problems).  Measurements: ``docs/performance.md``.

``solver="fatrop"`` solves the same transcription with FATROP instead
(:mod:`armocp.ocp.solvers`): the mesh states become variables tied to the interval ends by
continuity rows (FATROP's gap-closing constraints), so that stage k is (X_k; U_k and the
collocation states of interval k), the rows are ordered for it and the stage sizes handed over.
FATROP differentiates the NLP itself (CasADi's AD; its interface takes no assembled
derivatives).  On the arm it is much slower than IPOPT with MUMPS (``docs/performance.md``):
IPOPT stays the default.

A solve that does not succeed raises :class:`~armocp.errors.SolverError` naming the solver's
status and the most violated constraint by the name of its goal (or the defects).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from ..errors import ParameterError, SolverError, UnknownNameError
from .goals import Goal, InitialState, evaluate_goals
from .derivatives import POINT_ROWS_COMPILED_FROM, assemble, point_functions, point_row_functions
from .layout import Layout
from .solution import Solution
from .solvers import check_solver, fatrop_structure, solver_function, status_text

__all__ = ["DynamicProblem", "Parameter", "Points", "IPOPT_DEFAULTS", "lagrange", "SUCCESS_TOL"]

IPOPT_DEFAULTS = {"tol": 1e-8, "constr_viol_tol": 1e-9, "max_iter": 1000, "print_level": 0,
                  "linear_solver": "mumps", "mumps_pivtol": 1e-2, "perturb_always_cd": "yes", "sb": "yes",
                  "mu_strategy": "adaptive"}
#: largest scaled constraint residual of a successful solve
SUCCESS_TOL = 1e-6


def lagrange(nodes) -> list:
    """The Lagrange basis polynomials (numpy.poly1d) of ``nodes`` on [0, 1]."""
    basis = []
    for r, tr in enumerate(nodes):
        p = np.poly1d([1.0])
        for s, ts in enumerate(nodes):
            if s != r:
                p *= np.poly1d([1.0, -ts]) / (tr - ts)
        basis.append(p)
    return basis


class Parameter:
    """A named problem parameter (``DynamicProblem.parameter``): a value set at each solve."""

    def __init__(self, name, n, offset):
        self.name, self.n, self.offset = name, n, offset

    def __repr__(self):
        return f"Parameter({self.name!r}, {self.n})"


class Points:
    """What a goal sees of the transcribed problem: the mesh states, controls and outputs as
    expressions, the time grid, quadratures and parameter values."""

    #: the interval lengths (s) of a non-uniform mesh; None: N equal intervals of h
    hs = None

    def __init__(self, prob, Xm, Z, U, P):
        self.prob, self.ode, self._X, self._Z, self._U, self._P = prob, prob.ode, Xm, Z, U, P
        self.N, self.d, self.T, self.h = prob.N, prob.d, prob.T, prob.h
        self.t = prob.times()[0]
        self.hs = prob.hs
        self._y = {}

    def x(self, k):
        """States at mesh point k (0..N)."""
        return self._X[:, k]

    def u(self, k):
        """Controls on interval k (0..N-1)."""
        return self._U[:, k]

    def y(self, k):
        """Outputs at mesh point k, with the controls of the interval starting there (the
        last interval's at T)."""
        if self.ode.outputs is None:
            raise ParameterError(f"ODE {self.ode.name!r} has no outputs")
        if k not in self._y:
            self._y[k] = self.ode.outputs(self.x(k), self.u(min(k, self.N - 1)))
        return self._y[k]

    def signal(self, name, k):
        """A state, control or output by name at mesh point k."""
        kind = self.ode.kind(name)
        if kind == "state":
            return self.x(k)[self.ode.x_names.index(name)]
        if kind == "control":
            return self.u(min(k, self.N - 1))[self.ode.u_names.index(name)]
        return self.y(k)[self.ode.y_names.index(name)]

    def k_at(self, at) -> int:
        """The mesh point of a time: "initial", "final" or s (the nearest mesh point)."""
        if at == "initial":
            return 0
        if at == "final":
            return self.N
        if not (isinstance(at, (int, float)) and 0 <= at <= self.T + 1e-12):
            raise ParameterError(f"time {at!r}; expected 'initial', 'final' or a time in [0, {self.T:g}] s")
        if self.hs is not None:
            return int(np.argmin(np.abs(self.t - at)))
        return int(round(at / self.h))

    def ks_over(self, over):
        t0, t1 = over
        k0, k1 = self.k_at(t0), self.k_at(t1)
        return list(range(k0, k1 + 1))

    def value(self, v, n, names=None):
        """A goal's target: a Parameter, a scalar, a sequence of n or a {name: value} dict."""
        if isinstance(v, Parameter):
            if v.n != n:
                raise ParameterError(f"parameter {v.name!r} has {v.n} values; this goal needs {n}")
            return self._P[v.offset:v.offset + v.n]
        if isinstance(v, dict):
            missing = [m for m in names if m not in v]
            if missing:
                raise ParameterError(f"target values missing for {missing}")
            v = [v[m] for m in names]
        a = np.broadcast_to(np.asarray(v, float).ravel() if np.ndim(v) else float(v), (n,)) if np.ndim(v) == 0 \
            else np.asarray(v, float).ravel()
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise ParameterError(f"target {np.asarray(v).tolist()}: expected {n} finite values for {names}")
        return ca.DM(a)

    def duration(self):
        """The problem's duration in s: T, or with a free final time (``ODE.with_free_time``,
        whose time is normalised) the variable ``time.T``."""
        if self.ode.free_time:
            return self.x(self.N)[self.ode.x_names.index("time.T")]
        return self.T

    def dt(self, k=None):
        """The length of interval k (default: of every interval of an equal mesh) in s (an
        expression with a free final time)."""
        if self.hs is not None:
            if k is None:
                raise ParameterError("a non-uniform mesh has no single interval length: give the interval k")
            return self.duration() * (self.hs[min(k, self.N - 1)] / self.T)
        return self.duration() * (self.h / self.T)

    def integral_controls(self, fn):
        """sum_k dt_k fn(U_k): the exact integral over time (s) of a function of the
        piecewise-constant controls."""
        if self.hs is not None:
            return sum(self.dt(k) * fn(self.u(k)) for k in range(self.N))
        return self.dt() * sum(fn(self.u(k)) for k in range(self.N))

    def integral_states(self, fn):
        """sum_k sum_j dt_k b_j fn(Z_kj, U_k): the collocation quadrature over time (s; Radau:
        order 2d - 1)."""
        b = self.prob.weights()
        if self.hs is not None:
            return sum(self.dt(k) * sum(b[j] * fn(self._Z[:, k * self.d + j], self.u(k)) for j in range(self.d))
                       for k in range(self.N))
        return self.dt() * sum(b[j] * fn(self._Z[:, k * self.d + j], self.u(k))
                               for k in range(self.N) for j in range(self.d))


class DynamicProblem:
    """An optimal-control problem on [0, T] in N intervals (module docstring).

    ``DynamicProblem(ode, T, N, goals=[...], degree=2, scheme="radau", bounds=None,
    ipopt=None, compiled=True)``.  ``bounds``: {name: (lower, upper)} for states or controls
    at all times (over the ODE's own).  Parameters (:meth:`parameter`) must be declared
    before the goals that use them are added; the NLP is built at the first solve (or
    :meth:`build`) and reused.  ``compiled``: the point derivatives as compiled C when the
    ODE has a key; ``self.compiled`` says whether they are.
    ``mesh=None``: or N positive interval lengths as fractions of T (scaled to sum to 1;
    e.g. from :func:`armocp.ocp.mesh.split_mesh`); ``self.hs``: the lengths in s, None for N
    equal intervals; ``self.h``: T / N.  ``solver``: ``"ipopt"`` (default) or ``"fatrop"``
    (module docstring; ``fatrop``: FATROP's own options, over the IPOPT options it shares,
    :func:`~armocp.ocp.solvers.fatrop_options`); ``self.solver_name``.
    """

    def __init__(self, ode, T: float, N: int, goals=(), *, degree: int = 2, scheme: str = "radau",
                 bounds: dict | None = None, ipopt: dict | None = None, compiled: bool = True, mesh=None,
                 solver: str = "ipopt", fatrop: dict | None = None):
        if isinstance(N, bool) or not isinstance(N, int) or N < 2:
            raise ParameterError(f"N = {N!r} intervals; expected an integer >= 2")
        if not (isinstance(T, (int, float)) and math.isfinite(T) and T > 0):
            raise ParameterError(f"T = {T!r} s; expected a positive, finite duration")
        if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= 9:
            raise ParameterError(f"degree = {degree!r}; expected an integer in 1..9")
        if scheme not in ("radau", "legendre"):
            raise ParameterError(f"scheme {scheme!r}; expected 'radau' or 'legendre'")
        self.ode, self.N, self.T, self.d, self.scheme = ode, N, float(T), degree, scheme
        self.h = self.T / N
        self.hs = None
        if mesh is not None:
            frac = np.asarray(mesh, float).ravel()
            if frac.shape != (N,) or not np.all(np.isfinite(frac) & (frac > 0)):
                raise ParameterError(f"mesh = {np.asarray(mesh).tolist()}: expected {N} positive interval fractions")
            self.hs = self.T * frac / frac.sum()
        self.compiled = bool(compiled and ode.key is not None)
        self.ipopt = dict(IPOPT_DEFAULTS, **(ipopt or {}))
        self.solver_name, self.fatrop = check_solver(solver), dict(fatrop or {})
        self.goals: list[Goal] = []
        self.params: list[Parameter] = []
        self.n_params = 0
        self.stiffly_accurate = scheme == "radau"
        self.x_lower, self.x_upper = ode.x_lower.copy(), ode.x_upper.copy()
        self.u_lower, self.u_upper = ode.u_lower.copy(), ode.u_upper.copy()
        for name, (lo, hi) in (bounds or {}).items():
            kind = ode.kind(name)
            if kind == "output":
                raise ParameterError(f"bound on output {name!r}: use an OutputBand goal")
            arr_lo, arr_hi, names = ((self.x_lower, self.x_upper, ode.x_names) if kind == "state"
                                     else (self.u_lower, self.u_upper, ode.u_names))
            i = names.index(name)
            arr_lo[i] = -np.inf if lo is None else lo
            arr_hi[i] = np.inf if hi is None else hi
        self.solver = None
        for g in goals:
            self.add(g)

    # ------------------------------------------------------------------ composition
    def parameter(self, name: str, n: int = 1) -> Parameter:
        """A named parameter of n values, set at each :meth:`solve` (``params={name: ...}``)."""
        if self.solver is not None:
            raise ParameterError("parameters are declared before the problem is built")
        if any(p.name == name for p in self.params):
            raise ParameterError(f"parameter {name!r} declared twice")
        p = Parameter(name, int(n), self.n_params)
        self.params.append(p)
        self.n_params += p.n
        return p

    def add(self, goal: Goal):
        """Add a goal (cost or constraint); names must be unique."""
        if not isinstance(goal, Goal):
            raise ParameterError(f"{goal!r} is not a goal (armocp.ocp.goals)")
        if self.solver is not None:
            raise ParameterError("goals are added before the problem is built")
        if any(g.name == goal.name for g in self.goals):
            raise ParameterError(f"two goals named {goal.name!r}; give one a name=")
        self.goals.append(goal)
        return goal

    def goal(self, name: str) -> Goal:
        for g in self.goals:
            if g.name == name:
                return g
        raise UnknownNameError(f"no goal named {name!r}; goals: {[g.name for g in self.goals]}")

    # ------------------------------------------------------------------ building
    def _basis(self):
        tau = [0.0] + list(ca.collocation_points(self.d, self.scheme))
        basis = lagrange(tau)
        # C[r, j]: derivative of basis r at point j (per unit tau); D[r]: its value at tau = 1
        C = np.array([[np.polyder(p)(t) for t in tau] for p in basis])
        D = np.array([p(1.0) for p in basis])
        return np.array(tau), C, D

    def weights(self):
        """Quadrature weights of the collocation points on [0, 1] (integrals of their Lagrange
        polynomials)."""
        if not hasattr(self, "tau"):
            self.tau = self._basis()[0]
        return np.array([np.polyint(p)(1.0) for p in lagrange(self.tau[1:])])

    def _eliminated_initial(self):
        """The InitialState constraint that fixes every state, if the scheme lets X_0 be it."""
        if not self.stiffly_accurate:
            return None
        for g in self.goals:
            if isinstance(g, InitialState) and g.names is None and not g.is_cost and g.bounds is None \
                    and not g.tolerance and len(g.selected(self.ode)) == self.ode.nx:
                return g
        return None

    def build(self):
        """Build the NLP and IPOPT (once)."""
        if self.solver is not None:
            return self
        ode, N, d, nx, nu = self.ode, self.N, self.d, self.ode.nx, self.ode.nu
        self.tau, C, D = self._basis()
        h = self.h
        x0_goal = self._eliminated_initial()
        # FATROP's stages close their gaps by x_k+1 = (the state at the interval's end): the mesh
        # states are variables, and each interval's collocation states belong to its stage
        self.mesh_variables = not self.stiffly_accurate or self.solver_name == "fatrop"
        lay = self.layout = Layout(N, d, ode.x_names, ode.u_names, mesh_variables=self.mesh_variables,
                                   x0_variable=x0_goal is None)
        w = ca.MX.sym("w", lay.n)
        P = ca.MX.sym("p", self.n_params)
        Z = ca.reshape(w[lay.points.ravel().tolist()], nx, N * d)
        U = ca.reshape(w[lay.controls.ravel().tolist()], nu, N)
        pts0 = Points(self, None, None, None, P)
        if x0_goal is not None:
            X0 = pts0.value(x0_goal.value, nx, ode.x_names)
            X0 = ca.MX(X0) if isinstance(X0, ca.DM) else X0
        else:
            X0 = w[lay.X[0].tolist()]
        Xcols = [X0] + [w[lay.X[k].tolist()] for k in range(1, N + 1)]
        Xm = ca.horzcat(*Xcols)
        # mesh algebra as products with constant sparse matrices; W = [X_k Z_k,1..Z_k,d] per interval
        E0 = np.zeros((N, N * (d + 1)))
        E1 = np.zeros((N * d, N * (d + 1)))
        Er = np.zeros((N, N * d))
        for k in range(N):
            E0[k, k * (d + 1)] = 1.0
            for j in range(d):
                E1[k * d + j, k * (d + 1) + 1 + j] = 1.0
                Er[k, k * d + j] = 1.0
        sp = lambda a: ca.sparsify(ca.DM(a))  # noqa: E731
        W = ca.mtimes(Xm[:, :N], sp(E0)) + ca.mtimes(Z, sp(E1))
        Urep = ca.mtimes(U, sp(Er))
        scale = ca.repmat(ca.DM(ode.defect_scale), 1, N * d)
        # the dynamics enter through a placeholder: with it free the rows are linear in w and
        # their Jacobian is the constant mesh algebra
        Fs = ca.MX.sym("F", nx, N * d)
        if self.hs is not None:     # the rows of interval k's points take its own length
            h = ca.repmat(ca.DM(np.repeat(self.hs, d)).T, nx, 1)
        coll = (ca.mtimes(W, sp(np.kron(np.eye(N), C[:, 1:]))) - h * Fs) / (h * scale)
        per_stage = [ca.reshape(coll, nx * d, N)]
        if self.mesh_variables:     # continuity: x_k+1 minus the polynomial's end (exactly Z_k,d for Radau)
            D_end = np.where(abs(D) < 1e-13, 0.0, D).reshape(-1, 1)
            per_stage.append(Xm[:, 1:] - ca.mtimes(W, sp(np.kron(np.eye(N), D_end))))
        dyn = ca.vec(ca.vertcat(*per_stage))            # stage-ordered rows
        n_dyn = dyn.numel()
        rows_per_stage = nx * d + (nx if self.mesh_variables else 0)
        # goals
        pts = Points(self, Xm, Z, U, P)
        self.pts = pts
        f_terms, g_rows, lbg, ubg = [], [], [], []
        self.row_groups = [("collocation defects", np.concatenate(
            [k * rows_per_stage + np.arange(nx * d) for k in range(N)]))]
        if self.mesh_variables:
            self.row_groups.append(("continuity", np.concatenate(
                [k * rows_per_stage + nx * d + np.arange(nx) for k in range(N)])))
        terms = evaluate_goals([g for g in self.goals if g is not x0_goal], pts, first_row=n_dyn, point_rows=True)
        self.goal_functions = terms.values
        f_terms += terms.costs
        g_rows += terms.rows
        lbg += terms.lower
        ubg += terms.upper
        self.row_groups += terms.groups
        gg = ca.vertcat(*g_rows) if g_rows else ca.MX(0, 1)
        J = sum(f_terms) if f_terms else ca.MX(0)
        J = ca.MX(J) if not isinstance(J, ca.MX) else J
        K = ca.evalf(ca.substitute(ca.jacobian(dyn, w), ca.vertcat(P, ca.vec(Fs)),
                                   ca.DM.zeros(P.numel() + Fs.numel())))
        F = ode.f.map(N * d, "serial")(Z, Urep)
        dyn = ca.substitute(dyn, Fs, F)
        g = ca.vertcat(dyn, gg)
        self.ng, self.nw, self.n_dyn = g.numel(), lay.n, n_dyn
        self.lbg = np.concatenate([np.zeros(n_dyn)] + lbg)
        self.ubg = np.concatenate([np.zeros(n_dyn)] + ubg)
        lbw, ubw = np.zeros(lay.n), np.zeros(lay.n)
        for k, ix in enumerate(lay.X):
            if ix is not None:
                lbw[ix], ubw[ix] = self.x_lower, self.x_upper
        lbw[lay.points], ubw[lay.points] = self.x_lower, self.x_upper
        lbw[lay.controls], ubw[lay.controls] = self.u_lower, self.u_upper
        self.lbw, self.ubw = lbw, ubw
        t0 = time.perf_counter()
        (jac_fn, hess_fn), self.compiled = point_functions(self.ode, self.compiled)
        # a goal repeated over mesh points is mapped; at one point, taking its derivatives in SX
        # (seconds for a stiffness) costs more than it saves over the graph's
        mapped = [(r0, pr) for r0, pr in terms.point_rows if len(pr.points) > 1]
        point_rows = [(r0 - n_dyn, pr, point_row_functions(
            pr.function, self.ode.key, self.compiled and len(pr.points) >= POINT_ROWS_COMPILED_FROM))
                      for r0, pr in mapped]
        generic = None
        if point_rows:  # the other constraint goals' rows, apart
            firsts = {r0 for r0, _ in mapped}
            parts = [(v, idx - n_dyn) for v, (_, idx) in zip(terms.rows, terms.groups) if not (idx.size and idx[0] in firsts)]
            generic = (ca.vertcat(*[v for v, _ in parts]) if parts else ca.MX(0, 1),
                       np.concatenate([i for _, i in parts]).astype(int) if parts else np.zeros(0, int))
        jac_g, hess_lag = assemble(self.layout, w, P, g, gg, J, ca.sparsify(K), n_dyn, rows_per_stage, jac_fn, hess_fn,
                                   Xm=Xm, U=U, point_rows=point_rows, generic=generic)
        g, jac_g, hess_lag = self._stage_order(w, P, g, gg, n_dyn, rows_per_stage, jac_g, hess_lag)
        self.nlp = {"x": w, "p": P, "f": J, "g": g}
        self.solver = solver_function(self.solver_name, self.nlp, jac_g=jac_g, hess_lag=hess_lag, ipopt=self.ipopt,
                                      fatrop=self.fatrop, structure=self._fatrop_structure(jac_g, hess_lag))
        self.build_time_s = time.perf_counter() - t0
        self._g = ca.Function("g", [w, P], [g])
        self._split = ca.Function("split", [w, P], [Xm, Z, U])
        names = list(self.goal_functions)
        self._goal_values = ca.Function("goals", [w, P], [self.goal_functions[n] for n in names]) if names else None
        self._goal_names = names
        return self

    def _stage_order(self, w, P, g, gg, n_dyn, rows_per_stage, jac_g, hess_lag):
        """The constraint rows in stage order: each goal row goes after the collocation
        defects of the last stage whose variables it involves (a goal at mesh point k after
        interval k-1's defects, or k's when it reads interval k's controls) and before that
        stage's continuity rows, so that the constraint Jacobian is block-banded like the
        decision vector.  ``jac_g``, ``hess_lag`` (in the order
        [dynamics; goals]) are wrapped with the row permutation; ``self.lbg``, ``self.ubg``
        and ``self.row_groups`` follow it.  Returns (g, jac_g, hess_lag) in stage order."""
        stage_of = self.layout.stage_of
        goal_stage = np.zeros(gg.numel(), dtype=int)
        if gg.numel():
            rows, cols = (np.asarray(v, dtype=int) for v in ca.jacobian_sparsity(gg, w).get_triplet())
            np.maximum.at(goal_stage, rows, stage_of[cols])
        # per stage k: its defects, its goal rows, then its continuity rows (which reach X_k+1);
        # for FATROP the continuity rows (its gap-closing constraints) first
        i = np.arange(n_dyn)
        defect = i % rows_per_stage < self.ode.nx * self.d
        if self.solver_name == "fatrop":
            dyn_key, goal_key = 3 * (i // rows_per_stage) + np.where(defect, 1, 0), 3 * goal_stage + 2
        else:
            dyn_key, goal_key = 3 * (i // rows_per_stage) + np.where(defect, 0, 2), 3 * goal_stage + 1
        key = np.concatenate([dyn_key, goal_key])
        perm = np.argsort(key, kind="stable")            # new row i is old row perm[i]
        self.row_permutation = perm
        self.row_stage = key[perm] // 3
        self.gap_rows = np.concatenate([~defect, np.zeros(gg.numel(), bool)])[perm]
        if np.array_equal(perm, np.arange(perm.size)):
            return g, jac_g, hess_lag
        inv = np.argsort(perm)
        self.lbg, self.ubg = self.lbg[perm], self.ubg[perm]
        self.row_groups = [(name, inv[rows]) for name, rows in self.row_groups]
        g_old, jac_old = jac_g(w, P)
        jac = ca.Function("nlp_jac_g", [w, P], [g_old[perm.tolist()], jac_old[perm.tolist(), :]], ["x", "p"],
                          ["g", "jac_g_x"])
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
        hess = ca.Function("nlp_hess_l", [w, P, lam_f, lam_g], [hess_lag(w, P, lam_f, lam_g[inv.tolist()])],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        return g[perm.tolist()], jac, hess

    def _fatrop_structure(self, jac_g, hess_lag):
        """FATROP's stage sizes of the built NLP (:func:`~armocp.ocp.solvers.fatrop_structure`;
        stage k's state is its mesh state X_k, its controls U_k and collocation states), or
        None for IPOPT."""
        if self.solver_name != "fatrop":
            return None
        names = np.empty(self.ng, dtype=object)
        for name, rows in self.row_groups:
            names[rows] = name
        lay = self.layout
        x_sizes = [0 if ix is None else len(ix) for ix in lay.X]
        return fatrop_structure(lay.stage_of, jac_g.sparsity_out(1), hess_lag.sparsity_out(0), self.row_stage,
                                self.gap_rows, x_sizes, lambda r: names[r])

    # ------------------------------------------------------------------ values
    def param_vector(self, params: dict | None) -> np.ndarray:
        """The NLP's parameter vector from {name: value}."""
        params = dict(params or {})
        p = np.zeros(self.n_params)
        unknown = set(params) - {q.name for q in self.params}
        if unknown:
            raise UnknownNameError(f"unknown parameter(s) {sorted(unknown)}; declared: {[q.name for q in self.params]}")
        for q in self.params:
            if q.name not in params:
                raise ParameterError(f"parameter {q.name!r} ({q.n} values) not given")
            v = np.broadcast_to(np.asarray(params[q.name], float).ravel() if np.ndim(params[q.name])
                                else float(params[q.name]), (q.n,))
            if not np.all(np.isfinite(v)):
                raise ParameterError(f"parameter {q.name!r} = {v.tolist()}: expected finite values")
            p[q.offset:q.offset + q.n] = v
        return p

    def times(self):
        """Mesh times (N+1) and collocation-point times (N*d), s."""
        if not hasattr(self, "tau"):
            self.tau = self._basis()[0]
        if self.hs is not None:
            tm = np.concatenate([[0.0], np.cumsum(self.hs)])
            tm[-1] = self.T
            return tm, np.array([tm[k] + self.tau[j] * self.hs[k] for k in range(self.N) for j in range(1, self.d + 1)])
        tz = np.array([(k + self.tau[j]) * self.h for k in range(self.N) for j in range(1, self.d + 1)])
        return np.linspace(0.0, self.T, self.N + 1), tz

    def interval_lengths(self) -> np.ndarray:
        """The length of each interval (N), s."""
        return np.full(self.N, self.h) if self.hs is None else self.hs.copy()

    def pack(self, X, Z, U) -> np.ndarray:
        """w from states at the mesh (nx x N+1), collocation states (nx x N*d), controls
        (nu x N; clipped to their bounds)."""
        self.build()
        return self.layout.pack(X, Z, np.clip(np.asarray(U, float), self.u_lower[:, None], self.u_upper[:, None]))

    def unpack(self, w, p):
        """(X mesh states nx x N+1, Z collocation states, U controls) of w at parameters p."""
        self.build()
        return tuple(np.asarray(v) for v in self._split(w, p))

    def guess_constant(self, x, u) -> np.ndarray:
        """One state and one control vector for the whole mesh."""
        x, u = np.asarray(x, float).ravel(), np.asarray(u, float).ravel()
        return self.pack(np.tile(x[:, None], (1, self.N + 1)), np.tile(x[:, None], (1, self.N * self.d)),
                         np.tile(u[:, None], (1, self.N)))

    def remesh(self, N: int, ipopt: dict | None = None, mesh=None) -> "DynamicProblem":
        """The same problem (ODE, T, goals, parameters, bounds, degree, scheme) on N intervals
        (``mesh``: their fractions of T, default equal); ``ipopt``: its IPOPT options (over
        :data:`IPOPT_DEFAULTS`)."""
        new = type(self).__new__(type(self))
        DynamicProblem.__init__(new, self.ode, self.T, N, degree=self.d, scheme=self.scheme, ipopt=ipopt,
                                compiled=self.compiled, mesh=mesh)
        for attr in ("x_lower", "x_upper", "u_lower", "u_upper"):
            setattr(new, attr, getattr(self, attr).copy())
        new.solver_name, new.fatrop = self.solver_name, dict(self.fatrop)
        new.params, new.n_params, new.goals = list(self.params), self.n_params, list(self.goals)
        return new

    def simulate_controls(self, x0, U, t, rtol: float = 1e-10, atol: float = 1e-12):
        """States at the mesh times ``t`` (N+1 x nx) of the ODE integrated (CVODES) from x0
        under the piecewise-constant controls U (N x nu)."""
        x, u = ca.MX.sym("x", self.ode.nx), ca.MX.sym("u", self.ode.nu)
        dae, opts = {"x": x, "p": u, "ode": self.ode.f(x, u)}, {"reltol": rtol, "abstol": atol}
        steps = np.diff(np.asarray(t, float))
        F = [ca.integrator("F", "cvodes", dae, 0.0, self.h, opts)] * self.N if self.hs is None else \
            [ca.integrator("F", "cvodes", dae, 0.0, float(hk), opts) for hk in steps]
        xs = [np.asarray(x0, float).ravel()]
        for k in range(self.N):
            xs.append(np.asarray(F[k](x0=xs[-1], p=U[k])["xf"]).ravel())
        return np.array(xs)

    # ------------------------------------------------------------------ solving
    def solve(self, params=None, *, w0=None, lam0=None, solution_class=Solution) -> Solution:
        """Solve with the given parameter values; ``w0``: initial guess (default: the midpoint
        of each finite box, else 0); ``lam0``: multipliers (lam_x, lam_g) for a warm start.
        Raises SolverError (with ``.result``) unless IPOPT succeeds with every constraint
        within :data:`SUCCESS_TOL`."""
        self.build()
        p = self.param_vector(params) if not isinstance(params, np.ndarray) else params
        if w0 is None:
            lo, hi = np.where(np.isfinite(self.lbw), self.lbw, 0.0), np.where(np.isfinite(self.ubw), self.ubw, 0.0)
            w0 = np.where(np.isfinite(self.lbw) & np.isfinite(self.ubw), 0.5 * (lo + hi), lo + hi)
        warm = {} if lam0 is None else {"lam_x0": lam0[0], "lam_g0": lam0[1]}
        t0 = time.perf_counter()
        out = self.solver(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg, **warm)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(out["x"]).ravel()
        g = np.asarray(self._g(w, p)).ravel()
        viol = np.maximum(self.lbg - g, g - self.ubg)
        worst = [(float(viol[rows].max()) if rows.size else 0.0, name) for name, rows in self.row_groups]
        status = status_text(st)
        success = bool(st.get("success", False)) and max(v for v, _ in worst) <= SUCCESS_TOL
        X, Zv, U = self.unpack(w, p)
        goal_values = {}
        if self._goal_values is not None:
            vals = self._goal_values(w, p)
            vals = vals if isinstance(vals, (list, tuple)) else [vals]
            for name, v in zip(self._goal_names, vals):
                v = np.asarray(v).ravel()
                goal_values[name] = float(v[0]) if v.size == 1 else v
        res = solution_class(self, X.T, U.T, status=status, success=success, iterations=int(st.get("iter_count", -1)),
                             time_s=elapsed, objective=float(out["f"]), max_defect=worst[0][0], w=w, p=p,
                             lam_x=np.asarray(out["lam_x"]).ravel(), lam_g=np.asarray(out["lam_g"]).ravel(),
                             goal_values=goal_values, violations={n: v for v, n in worst if v > SUCCESS_TOL})
        res.stages = [{"N": self.N, "status": status, "iterations": res.iterations, "time_s": elapsed,
                       "objective": res.objective, "solver": self.solver_name}]
        if not success:
            v, name = max(worst)
            why = (f"largest violated constraint group: {name} ({v:.3g})" if v > SUCCESS_TOL else
                   f"the constraints hold (largest residual {v:.3g}, {name}) but the point is not optimal")
            err = SolverError(f"collocation problem on {self.N} intervals not solved: {self.solver_name.upper()} status {status!r} "
                              f"after {res.iterations} iterations ({elapsed:.1f} s); {why}")
            err.result = res
            raise err
        return res
