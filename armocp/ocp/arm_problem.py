"""Dynamic problems of the virtual arm: the generic transcription on the arm's ODE, with
guesses that satisfy the dynamics (the arm simulated by CVODES), warm starts from another
mesh, and re-simulation of a plan with the whole arm (spindles and GTOs included).

:class:`ArmProblem` picks the arm's ODE (:func:`~armocp.ocp.ode.arm_ode`): the spindles
join only when a goal names an afferent (``<m>.Ia``, ``<m>.II``) or ``gamma=True`` makes the
fusimotor drives controls.  With ``free_time=(T_min, T_max)`` the duration is a variable
(:meth:`~armocp.ocp.ode.ODE.with_free_time`: the state ``time.T``, s, on the normalised time
s = t / T in [0, 1]); a :class:`~armocp.ocp.goals.MinimumTime` goal weighs it.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError, SolverError
from .goals import InitialState
from .ode import GAMMA_FIXED, arm_ode
from .solution import Solution
from .transcription import DynamicProblem, lagrange

__all__ = ["ArmProblem", "ArmSolution", "needs_spindles"]

AFFERENTS = ("Ia", "II")


def needs_spindles(goals) -> bool:
    """Whether a goal names a spindle afferent (its ``signal`` or ``axes``)."""
    for g in goals:
        names = [getattr(g, "signal", None)] + list(getattr(g, "axes", []) or [])
        if any(isinstance(n, str) and n.rsplit(".", 1)[-1] in AFFERENTS for n in names):
            return True
    return False


def _time_bounds(free_time):
    try:
        lo, hi = (float(v) for v in free_time)
    except (TypeError, ValueError):
        raise ParameterError(f"free_time = {free_time!r}; expected (T_min, T_max) in s") from None
    if not (0 < lo < hi < np.inf):
        raise ParameterError(f"free_time = {free_time!r}; expected 0 < T_min < T_max < inf (s)")
    return lo, hi


def _midpoints(c) -> np.ndarray:
    """The midpoint (s) of each interval of a problem's mesh."""
    if c.hs is None:
        return (np.arange(c.N) + 0.5) * c.h
    tm = c.times()[0]
    return 0.5 * (tm[:-1] + tm[1:])


class ArmSolution(Solution):
    """A :class:`~armocp.ocp.solution.Solution` of the arm: also ``alpha`` (N x n_muscles)
    and ``hand`` (N+1 x 2, (x, z) in m), :meth:`resimulate` with the whole arm and
    :meth:`hand_error`."""

    @property
    def alpha(self) -> np.ndarray:
        arm = self.problem_object.arm
        return self.u[:, [self.u_names.index(f"alpha.{m}") for m in arm.muscles]]

    @property
    def hand(self) -> np.ndarray:
        return np.column_stack([self["hand.x"], self["hand.z"]])

    def resimulate(self, gamma: float = GAMMA_FIXED, rtol: float = 1e-8, atol: float = 1e-10,
                   method: str | None = None):
        """Forward-simulate the whole arm (spindles and GTOs included) from the plan's initial
        state under its piecewise-constant drives, sampled on the mesh (``method``: the
        integrator, :func:`armocp.simulate`'s default when None, e.g. ``"cvodes"`` for a check
        by another integrator); returns the :class:`~armocp.simulation.SimResult`."""
        return self.problem_object.simulate_drives(self.x[0], list(zip(self.t[:-1], self.u)), self.t, gamma,
                                                   rtol, atol, method)

    def hand_error(self, sim=None) -> np.ndarray:
        """Distance (m) between the planned hand path and a re-simulation's, per mesh point."""
        sim = self.resimulate() if sim is None else sim
        return np.hypot(sim["hand.x"] - self.hand[:, 0], sim["hand.z"] - self.hand[:, 1])


class ArmProblem(DynamicProblem):
    """A :class:`~armocp.ocp.transcription.DynamicProblem` of a VirtualArm (module docstring).

    ``ArmProblem(arm, T, N, goals, start=None, gamma=False, spindles=None, free_time=None,
    **options)``; options as DynamicProblem's.  ``start``: a static solution (its settled
    state) or a full arm state: the initial state, fixed (an
    :class:`~armocp.ocp.goals.InitialState`).  ``spindles=None``: included when a goal needs
    them.  ``free_time``: (T_min, T_max) in s makes the duration a variable within them; ``T``
    is then its guess (simulated guesses run for T s), the problem's own time is normalised
    (``self.T`` = 1, goals' times are fractions of the duration) and a solution's ``t`` is in
    seconds."""

    solution_class = ArmSolution

    def __init__(self, arm, T, N, goals=(), *, start=None, gamma: bool = False, spindles: bool | None = None,
                 free_time=None, **kw):
        goals = list(goals)
        spindles = needs_spindles(goals) if spindles is None else spindles
        self.arm = arm
        ode = arm_ode(arm, spindles=spindles, gamma=gamma)
        self.T_guess = None
        if free_time is not None:
            lo, hi = _time_bounds(free_time)
            if not (isinstance(T, (int, float)) and lo <= T <= hi):
                raise ParameterError(f"T = {T!r} s is the guess of the free duration; expected it within "
                                     f"free_time = ({lo:g}, {hi:g}) s")
            ode = arm.derived(("ocp-ode free time", spindles, bool(gamma), lo, hi),
                              lambda: ode.with_free_time(bounds=(lo, hi)))
            self.T_guess, T = float(T), 1.0
        super().__init__(ode, T, N, (), **kw)
        self.idx = list(self.ode.full_index)
        self.x0 = None
        if start is not None:
            x_full = start.state() if hasattr(start, "state") else np.asarray(start, float).ravel()
            if x_full.shape != (arm.nx,):
                raise ParameterError(f"start: a static solution or a full arm state of {arm.nx} values; "
                                     f"got {x_full.shape}")
            self.x0 = self.reduce(x_full)
            self.add(InitialState(self.x0, None if self.T_guess is None else self.ode.state_names))
        for g in goals:
            self.add(g)

    def solve_staged(self, *, guess_alpha, coarse: int | None = 10, reach: bool = True, ipopt=None, progress=None):
        """Solve on ``coarse`` intervals first and refine to N (:func:`armocp.ocp.recipes.solve_staged`)
        from the arm simulated from ``start`` under the static pattern ``guess_alpha``;
        ``reach``: the first solve with the reach's options and retry policy
        (:data:`~armocp.ocp.recipes.REACH_FIRST_IPOPT`), else IPOPT's adaptive defaults.
        Returns the solution."""
        from .recipes import REACH_FIRST_IPOPT, REACH_RETRY_IPOPT, solve_staged

        if self.x0 is None:
            raise ParameterError("solve_staged simulates its guess from the start: build the problem with start=")
        a = np.clip(np.asarray(guess_alpha, float).ravel(), 0, 1)
        u = np.array([a[self.arm.muscles.index(n.split(".", 1)[1])] if n.startswith("alpha.") else GAMMA_FIXED
                      for n in self.ode.u_names])
        _, sol = solve_staged(self.remesh, {}, self.N, coarse=coarse, guess=lambda c: c.guess_simulated(self.x0, u),
                              first_ipopt=REACH_FIRST_IPOPT if reach else None,
                              retry_ipopt=REACH_RETRY_IPOPT if reach else None, ipopt=ipopt, progress=progress)
        return sol

    def remesh(self, N, ipopt=None, mesh=None):
        new = super().remesh(N, ipopt, mesh)
        new.arm, new.idx, new.x0, new.T_guess = self.arm, self.idx, self.x0, self.T_guess
        return new

    def solve(self, params=None, **kw):
        kw.setdefault("solution_class", self.solution_class)
        return super().solve(params, **kw)

    # ------------------------------------------------------------------ states
    def reduce(self, x_full) -> np.ndarray:
        """This problem's arm states (without ``time.T``) from a full arm state."""
        return np.asarray(x_full, float)[self.idx]

    def full_state(self, xr, gamma: float = GAMMA_FIXED) -> np.ndarray:
        """A full arm state from this problem's state (``time.T``, if there, dropped); spindles
        not in it settled at their fascicle lengths for gamma_stat = gamma_dyn = ``gamma``."""
        arm = self.arm
        x = np.zeros(arm.nx)
        x[self.idx] = np.asarray(xr, float).ravel()[:len(self.idx)]
        if len(self.idx) < arm.nx:
            for m in arm.muscles:
                lce = x[arm.index(f"{m}.Lce")]
                sp = [arm.index(f"{m}.spindle.{s}") for s in arm.spindle.x_names]
                x[sp] = np.asarray(arm.spindle.settled_state_fun([lce, gamma, gamma])).ravel()
        return x

    def state_bounds(self):
        """Lower and upper bound of every state (``ode.x_names``; their units)."""
        return self.x_lower.copy(), self.x_upper.copy()

    # ------------------------------------------------------------------ simulation
    def _inputs(self, u, gamma):
        """The arm's input vector from a control vector (gammas at ``gamma`` unless controls)."""
        arm, ode = self.arm, self.ode
        full = arm.inputs(0.0, gamma, gamma)
        u = np.clip(np.asarray(u, float).ravel(), self.u_lower, self.u_upper)
        for i, n in enumerate(ode.u_names):
            full[arm.u_names.index(n)] = u[i]
        return full

    def simulate_drives(self, x0, pieces, t_grid, gamma: float = GAMMA_FIXED, rtol: float = 1e-8,
                        atol: float = 1e-10, method: str | None = None):
        """The whole arm (:func:`armocp.simulate` with ``method``, its default integrator when
        None) from this problem's state ``x0`` under piecewise-constant controls ``pieces``
        [(t_start s, u)], sampled at ``t_grid``."""
        from ..simulation import simulate

        u = [(float(t), self._inputs(a, gamma)) for t, a in pieces]
        return simulate(self.arm, float(t_grid[-1]), u=u, x0=self.full_state(x0, gamma), t_grid=t_grid,
                        rtol=rtol, atol=atol, method=method)

    def simulate_controls(self, x0, U, t, **kw):
        sim = self.simulate_drives(x0, list(zip(t[:-1], U)), t, **kw)
        return np.asarray(sim.x)[:, self.idx]

    def _run(self, x0, pieces, duration=None):
        """:meth:`simulate_drives` sampled at every mesh and collocation point: (X, Z).  With a
        free time the simulation runs ``duration`` s (default :attr:`T_guess`) and the states
        get ``time.T`` = duration."""
        tm, tz = self.times()
        scale = 1.0
        if self.T_guess is not None:
            scale = self.T_guess if duration is None else float(duration)
            tm, tz = tm * scale, tz * scale
        grid = np.unique(np.round(np.concatenate([tm, tz, [t for t, _ in pieces]]), 12))
        try:
            sim = self.simulate_drives(x0, pieces, grid)
        except SolverError as exc:
            raise SolverError(f"the simulated initial guess failed: {exc}") from exc
        xs = np.asarray(sim.x)[:, self.idx].T
        if self.T_guess is not None:
            xs = np.vstack([xs, np.full((1, xs.shape[1]), scale)])
        at = lambda ts: xs[:, np.searchsorted(grid, np.round(ts, 12))]  # noqa: E731  (ts in grid)
        return at(tm), at(tz)

    # ------------------------------------------------------------------ guesses
    def guess_simulated(self, x0, alpha) -> np.ndarray:
        """A guess that satisfies the dynamics: the arm simulated from ``x0`` under the
        constant controls ``alpha``, sampled at every mesh and collocation point."""
        u = np.clip(np.asarray(alpha, float).ravel(), self.u_lower, self.u_upper)
        X, Z = self._run(np.asarray(x0, float).ravel(), [(0.0, u)])
        return self.pack(X, Z, np.tile(u[:, None], (1, self.N)))

    def guess_controls(self, x0, U) -> np.ndarray:
        """A guess that satisfies the dynamics: the arm simulated from ``x0`` under the
        piecewise-constant controls ``U`` (one row per interval of this mesh, the columns
        ``ode.u_names``), sampled at every mesh and collocation point."""
        U = np.asarray(U, float)
        if U.shape != (self.N, len(self.ode.u_names)):
            raise ParameterError(f"controls of shape {U.shape}; expected ({self.N}, {len(self.ode.u_names)}): "
                                 f"one row per interval, one column per control")
        U = np.clip(U, self.u_lower, self.u_upper)
        starts = self.times()[0][:-1] * (self.T_guess or 1.0)  # in s (a free time's guess: T_guess)
        X, Z = self._run(np.asarray(x0, float).ravel(), list(zip(starts, U)))
        return self.pack(X, Z, U.T)

    def _check_same(self, sol):
        if not (isinstance(sol, Solution) and getattr(sol.colloc, "arm", None) is self.arm
                and abs(sol.colloc.T - self.T) <= 1e-12 and sol.colloc.ode is self.ode):
            raise ParameterError("a guess from another mesh needs a solution of the same arm and duration T")
        return sol.colloc

    def guess_resimulated(self, sol) -> np.ndarray:
        """A guess from another mesh's plan: its controls re-simulated from its initial state
        and sampled on this mesh, each new interval's control the plan's at its midpoint."""
        old = self._check_same(sol)
        X, Z = self._run(sol.x[0], list(zip(sol.t[:-1], sol.u)), sol.t[-1])
        k = self._old_interval(old)
        return self.pack(X, Z, sol.u[k].T)

    def _old_interval(self, old):
        """The interval of ``old``'s mesh that holds the midpoint of each of this mesh's."""
        if self.hs is None and old.hs is None:
            mid = (np.arange(self.N) + 0.5) * self.h
            return np.minimum((mid / old.h).astype(int), old.N - 1)
        return np.minimum(np.searchsorted(old.times()[0], _midpoints(self), side="right") - 1, old.N - 1)

    def guess_from(self, sol) -> np.ndarray:
        """A guess from another mesh's solution: states from its collocation polynomials at
        the new times, controls from its zero-order hold at each new interval's midpoint."""
        old = self._check_same(sol)
        X, Z, _ = old.unpack(sol.w, sol.p)
        basis = lagrange(old.tau)

        tm_old, h_old = old.times()[0], old.interval_lengths()

        def poly(t):
            if old.hs is None:
                k = np.minimum((t / old.h).astype(int), old.N - 1)
                r = t / old.h - k
            else:
                k = np.clip(np.searchsorted(tm_old, t, side="right") - 1, 0, old.N - 1)
                r = (t - tm_old[k]) / h_old[k]
            out = X[:, k] * basis[0](r)
            for j in range(1, old.d + 1):
                out += Z[:, k * old.d + j - 1] * basis[j](r)
            return out

        tm, tz = self.times()
        return self.pack(poly(tm), poly(tz), sol.u[self._old_interval(old)].T)

    def multipliers_from(self, sol):
        """Initial multipliers (lam_x, lam_g) from another mesh's solution, for a warm start.

        A defect multiplier approximates h b_j p(t) (quadrature weight b_j, costate p; the
        costate estimate of Radau/Gauss collocation, Garg et al. 2010, Automatica 46:1843),
        and so does a collocation state's bound multiplier (a control's: h alone): each is
        divided by its old h b_j, interpolated in time and multiplied by the new h b_j.
        Continuity multipliers and mesh-state bounds are costates at the mesh points; the
        goals' rows carry over."""
        if (not isinstance(sol, Solution) or getattr(sol.colloc, "arm", None) is not self.arm
                or abs(sol.colloc.T - self.T) > 1e-12 or (sol.colloc.d, sol.colloc.scheme) != (self.d, self.scheme)):
            raise ParameterError("multipliers_from needs a solution of the same arm, T, degree and scheme")
        if sol.lam_g is None or sol.lam_x is None:
            raise ParameterError("the solution carries no multipliers")
        self.build()
        old, lay, olay = sol.colloc, self.layout, sol.colloc.layout
        tm_old, tz_old = old.times()
        tm, tz = self.times()
        mid_old, mid = _midpoints(old), _midpoints(self)
        b_old, b_new = (np.tile(c.weights(), c.N) * (c.h if c.hs is None else np.repeat(c.hs, c.d))
                        for c in (old, self))
        h_old, h_new = (c.h if c.hs is None else c.hs for c in (old, self))

        def at(block, t_from, t_to, s_from, s_to):
            # rows x len(t_from), as densities (divided by s_from), interpolated, times s_to
            return np.array([np.interp(t_to, t_from, row) for row in block / s_from]) * s_to

        lam_x = np.zeros(self.nw)
        lam_x[lay.points] = at(sol.lam_x[olay.points].T, tz_old, tz, b_old, b_new).T
        lam_x[lay.controls] = at(sol.lam_x[olay.controls].T, mid_old, mid, h_old, h_new).T
        for k in range(self.N + 1):
            if lay.X[k] is not None and (k == 0 or not self.stiffly_accurate):
                kk = [j for j in range(old.N + 1) if olay.X[j] is not None]
                vals = np.array([sol.lam_x[olay.X[j]] for j in kk]).T
                lam_x[lay.X[k]] = [np.interp(tm[k], tm_old[kk], row) for row in vals]
        old_rows = dict(old.row_groups)
        lam_g = np.zeros(self.ng)
        for name, rows in self.row_groups:
            v = sol.lam_g[old_rows[name]]
            if name == "collocation defects":
                v = at(v.reshape(old.N * old.d, -1).T, tz_old, tz, b_old, b_new).T.ravel()
            elif name == "continuity":
                v = at(v.reshape(old.N, -1).T, tm_old[1:], tm[1:], 1.0, 1.0).T.ravel()
            lam_g[rows] = v
        return lam_x, lam_g
