"""Direct collocation of the virtual arm's optimal-control problems (IPOPT, MUMPS)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import ParameterError, SolverError
from .ocp import LCE_BOUNDS, PostureSolution

__all__ = ["Collocation", "OCPSolution", "hold_problem", "reach_problem"]


# ======================================================================================
# direct collocation
# ======================================================================================

@dataclass
class OCPSolution:
    """Result of a :class:`Collocation` solve (SI units).

    ``t`` mesh times (s, N+1), ``x`` the optimised mechanical and muscle states at the mesh
    points (N+1 x n, names ``x_names``), ``alpha`` piecewise-constant drives (N x n_muscles,
    held on [t_k, t_k+1)), ``hand`` (N+1 x 2, (x, z) m), ``status``, ``success``,
    ``iterations``, ``time_s`` (IPOPT wall time), ``objective`` (integral of sum alpha^2, s),
    ``max_defect`` (largest collocation residual at the solution), ``n_variables``."""

    colloc: object = field(repr=False)
    t: np.ndarray
    x: np.ndarray
    alpha: np.ndarray
    hand: np.ndarray
    status: str
    success: bool
    iterations: int
    time_s: float
    objective: float
    max_defect: float
    n_variables: int
    x_names: list = field(default_factory=list)

    def resimulate(self, gamma: float = 0.3, dt_out=None, rtol: float = 1e-8, atol: float = 1e-10):
        """Forward-simulate the whole arm (spindles included) with CVODES from the problem's
        initial state under these piecewise-constant drives; returns the SimResult on the mesh."""
        from .simulate import simulate

        c = self.colloc
        arm = c.arm
        U = [arm.inputs(np.clip(a, 0, 1), gamma, gamma) for a in self.alpha]
        U.append(U[-1])
        t = self.t

        def u_of(tt):
            k = min(int(np.searchsorted(t, tt + 1e-12, side="right")) - 1, len(U) - 1)
            return U[k]
        x0 = c.full_state(self.x[0], gamma)
        return simulate(arm, float(t[-1]), u=u_of, x0=x0, t_grid=t, rtol=rtol, atol=atol)


class Collocation:
    """Direct collocation of the arm's optimal-control problems for IPOPT (MUMPS).

    Mesh of ``N`` equal intervals on [0, T]; on each, a polynomial of degree ``degree`` through
    the collocation points of ``scheme`` (``"radau"``: Radau IIA, stiffly accurate and
    L-stable -- the default, since the fascicle-mass mode of the Virtual Muscle is stiff;
    or ``"legendre"``; points from ``casadi.collocation_points``).  Controls: alpha per
    interval (piecewise constant, bounds [0, 1]), the zero-order hold the integrator uses,
    so a solution can be re-simulated exactly as planned.

    States: the joint angles and speeds and every muscle state (fascicle length and speed,
    activation filters, yield, sag).  The spindles are left out: in these open-loop
    problems they observe the fascicles but do not act on the mechanics, so they add 8
    states per muscle and nothing to the problem; the afferents are recovered by
    re-simulation (:meth:`OCPSolution.resimulate`).

    Dynamics: the arm's own ``f(x, u)`` (one SX graph, evaluated at all collocation points
    through ``Function.map``, and the mesh algebra as products with constant sparse
    matrices, so that the NLP is a few MX nodes), explicit in the skeleton (the two-joint
    ABA is a 2 x 2 solve and well conditioned).  The fascicle-speed rows are scaled into
    the implicit force-balance form of the muscle-mass equation (see :meth:`_scale`);
    continuity and boundary rows stay in state units.  The objective is the effort
    integral of sum alpha^2 (s).  Not yet reliable: see the module docstring.
    """

    def __init__(self, arm, N: int, T: float, degree: int = 3, scheme: str = "radau", ipopt: dict | None = None):
        if arm.massless:
            raise ParameterError("collocation is built for the mass-model arm (massless=False)")
        if not (isinstance(N, int) and N >= 2):
            raise ParameterError(f"N = {N!r} intervals; expected an integer >= 2")
        if not (T > 0 and math.isfinite(T)):
            raise ParameterError(f"T = {T!r} s; expected a positive duration")
        if scheme not in ("radau", "legendre"):
            raise ParameterError(f"scheme {scheme!r}; expected 'radau' or 'legendre'")
        self.arm, self.N, self.T, self.d, self.scheme = arm, N, float(T), int(degree), scheme
        nm = len(arm.muscles)
        idx = list(range(2 * arm.nq))
        for m in arm.muscles:
            sl = arm._mslice[m]
            idx += list(range(sl.start, sl.stop))
        self.idx = idx
        self.x_names = [arm.x_names[i] for i in idx]
        self.nx, self.nm = len(idx), nm
        x, u = arm.dae["x"], arm.dae["p"]
        ode = arm.dae["ode"][idx]
        xr = ca.vertcat(*[x[i] for i in idx])
        # the kept rows depend on the kept states and alpha only (spindles: observers)
        other = ca.vertcat(*[x[i] for i in range(arm.nx) if i not in set(idx)], u[nm:])
        if ca.depends_on(ode, other):
            raise ParameterError("the arm's mechanics depend on spindle states or gamma; collocation assumes not")
        self.f = ca.Function("f_red", [xr, u[:nm]], [ode], ["x", "alpha"], ["xdot"])
        sk = arm.skeleton
        qs = ca.SX.sym("q", arm.nq)
        p3 = sk.frame_position("hand")(qs)
        self.hand_fn = ca.Function("hand", [qs], [ca.vertcat(p3[0], p3[2])])
        self._build(ipopt)

    # ------------------------------------------------------------------ NLP
    def _build(self, ipopt):
        N, d, nx, nm, arm = self.N, self.d, self.nx, self.nm, self.arm
        tau = [0.0] + list(ca.collocation_points(d, self.scheme))
        C = np.zeros((d + 1, d + 1))   # C[r, j]: derivative of basis r at point j
        D = np.zeros(d + 1)            # continuity: end of interval = sum D[r] Z_r
        for r in range(d + 1):
            coeff = np.poly1d([1.0])
            for s in range(d + 1):
                if s != r:
                    coeff *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
            D[r] = coeff(1.0)
            dcoeff = np.polyder(coeff)
            for j in range(d + 1):
                C[r, j] = dcoeff(tau[j])
        self.tau = np.array(tau)
        h = self.T / N
        self.h = h
        X = ca.MX.sym("X", nx, N + 1)          # mesh points
        Z = ca.MX.sym("Z", nx, N * d)          # collocation points, interval-major
        U = ca.MX.sym("U", nm, N)
        P = ca.MX.sym("P", nx + arm.nq + arm.nq)   # x0, q_final, qdot_final
        x0p, qf, vf = P[:nx], P[nx:nx + arm.nq], P[nx + arm.nq:]
        scale = ca.DM(self._scale())
        # whole-mesh linear algebra with constant sparse matrices (a handful of MX nodes, so
        # that CasADi differentiates one mapped call of f rather than N*d slices):
        # W = [X_0 Z_0,1..Z_0,d  X_1 Z_1,1 ...] (nx x N(d+1))
        E0 = np.zeros((N, N * (d + 1)))
        E1 = np.zeros((N * d, N * (d + 1)))
        Er = np.zeros((N, N * d))
        for k in range(N):
            E0[k, k * (d + 1)] = 1.0
            for j in range(d):
                E1[k * d + j, k * (d + 1) + 1 + j] = 1.0
                Er[k, k * d + j] = 1.0
        W = ca.mtimes(X[:, :N], ca.sparsify(ca.DM(E0))) + ca.mtimes(Z, ca.sparsify(ca.DM(E1)))
        Cbig = ca.sparsify(ca.DM(np.kron(np.eye(N), C[:, 1:])))      # derivative at the points
        Dbig = ca.sparsify(ca.DM(np.kron(np.eye(N), D.reshape(-1, 1))))  # interval end values
        Urep = ca.mtimes(U, ca.sparsify(ca.DM(Er)))                    # alpha at every point
        F = self.f.map(N * d, "serial")(Z, Urep)
        coll = (ca.mtimes(W, Cbig) - h * F) / (h * ca.repmat(scale, 1, N * d))
        cont = ca.mtimes(W, Dbig) - X[:, 1:]   # continuity and initial rows are in state units
        dvec = ca.vertcat(ca.vec(coll), ca.vec(cont))
        g = [dvec, X[:, 0] - x0p, X[:arm.nq, N] - qf, X[arm.nq:2 * arm.nq, N] - vf]
        self.n_defects = dvec.numel()
        gall = ca.vertcat(*g)
        w = ca.vertcat(ca.vec(X), ca.vec(Z), ca.vec(U))
        J = h * ca.sumsqr(U)
        opts = {"ipopt": dict({"tol": 1e-8, "constr_viol_tol": 1e-10, "max_iter": 1000, "print_level": 0,
                               "linear_solver": "mumps", "sb": "yes", "mu_strategy": "adaptive"}, **(ipopt or {})),
                "print_time": False}
        t0 = time.perf_counter()
        self.solver = ca.nlpsol("collocation", "ipopt", {"x": w, "p": P, "f": J, "g": gall}, opts)
        self.build_time_s = time.perf_counter() - t0
        self.nw = w.numel()
        self.lbg = np.zeros(gall.numel())
        self.ubg = np.zeros(gall.numel())
        # bounds: alpha in [0, 1]; fascicle lengths in the modelled range; joints in range
        lo_x = np.full(nx, -np.inf)
        hi_x = np.full(nx, np.inf)
        for k, n in enumerate(self.x_names):
            if n.endswith(".Lce"):
                lo_x[k], hi_x[k] = LCE_BOUNDS
        lo_x[:arm.nq], hi_x[:arm.nq] = arm.skeleton.lower, arm.skeleton.upper
        self.lbw = np.concatenate([np.tile(lo_x, N + 1), np.tile(lo_x, N * d), np.zeros(nm * N)])
        self.ubw = np.concatenate([np.tile(hi_x, N + 1), np.tile(hi_x, N * d), np.ones(nm * N)])
        self._split = ca.Function("split", [w], [X, Z, U])
        self._g = ca.Function("g", [w, P], [dvec])

    def _scale(self):
        # Row scale of each state's defect (its derivative's natural size).  The fascicle
        # speed row is divided by F0/(m_eff L0) (L0/s^2 per F0): it becomes the mass model's
        # force balance in implicit form, (m_eff L0/F0) dVce/dt - (F_SE - F_CE) = 0, in F0
        # -- the stiff fascicle-mass equation with O(1) coefficients instead of ~1e5.
        s = np.ones(self.nx)
        for k, n in enumerate(self.x_names):
            if n.endswith(".Vce"):
                mus = self.arm.muscle[n.split(".")[0]]
                s[k] = mus.F0 / (mus.m_eff * mus.L0)
        return s

    # ------------------------------------------------------------------ helpers
    def reduce(self, x_full) -> np.ndarray:
        """The collocation state (mechanics + muscles) of a full arm state."""
        return np.asarray(x_full, float)[self.idx]

    def full_state(self, xr, gamma: float = 0.3) -> np.ndarray:
        """A full arm state from a collocation state, spindles settled at its fascicle lengths."""
        arm = self.arm
        x = np.zeros(arm.nx)
        x[self.idx] = xr
        for m in arm.muscles:
            L = x[arm._mslice[m]][0]
            x[arm._sslice[m]] = np.asarray(arm.spindle.settled_state_fun([L, gamma, gamma])).ravel()
        return x

    def guess(self, x_start, x_end, a_start, a_end) -> np.ndarray:
        """Initial guess: states and drives interpolated linearly in time between two
        (static) solutions; equal ends give a constant guess."""
        N, d = self.N, self.d
        ts = np.linspace(0, 1, N + 1)
        tz = np.array([(k + self.tau[j]) / N for k in range(N) for j in range(1, d + 1)])
        xs, xe = np.asarray(x_start, float), np.asarray(x_end, float)
        X = np.outer(xs, 1 - ts) + np.outer(xe, ts)
        Z = np.outer(xs, 1 - tz) + np.outer(xe, tz)
        tu = (np.arange(N) + 0.5) / N
        U = np.outer(np.asarray(a_start, float), 1 - tu) + np.outer(np.asarray(a_end, float), tu)
        return np.concatenate([X.ravel(order="F"), Z.ravel(order="F"), np.clip(U, 0, 1).ravel(order="F")])

    def solve(self, x0, q_final, qdot_final=None, w0=None) -> OCPSolution:
        """Solve from the collocation state ``x0`` to joint angles ``q_final`` (rad) at rest
        (or ``qdot_final`` rad/s) at T.  Raises SolverError (with ``.result``) if IPOPT fails."""
        arm = self.arm
        x0 = np.asarray(x0, float).ravel()
        if x0.shape != (self.nx,):
            raise ParameterError(f"x0 has {x0.size} values; expected {self.nx} (Collocation.x_names)")
        qf = np.asarray(q_final, float).ravel()
        vf = np.zeros(arm.nq) if qdot_final is None else np.asarray(qdot_final, float).ravel()
        p = np.concatenate([x0, qf, vf])
        if w0 is None:
            w0 = self.guess(x0, x0, np.full(self.nm, 0.3), np.full(self.nm, 0.3))
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        X, Z, U = (np.asarray(v) for v in self._split(w))
        defect = float(np.max(np.abs(np.asarray(self._g(w, p)))))
        g = np.asarray(sol["g"]).ravel()
        viol = float(np.max(np.abs(g)))
        t = np.linspace(0, self.T, self.N + 1)
        hand = np.asarray(self.hand_fn.map(self.N + 1)(X[:arm.nq])).T
        status = st.get("return_status", "unknown")
        success = bool(st.get("success", False)) and viol < 1e-6
        res = OCPSolution(self, t, X.T, U.T, hand, status, success, int(st.get("iter_count", -1)), elapsed,
                          float(sol["f"]), defect, self.nw, list(self.x_names))
        res._w = w
        if not success:
            err = SolverError(f"collocation problem not solved: IPOPT status {status!r} after {res.iterations} "
                              f"iterations; largest constraint violation {viol:.3g} (collocation defects "
                              f"{defect:.3g}, terminal joint error {np.abs(X[:arm.nq, -1] - qf).max():.3g} rad)")
            err.result = res
            raise err
        return res


def hold_problem(sol: PostureSolution, T: float = 0.5, N: int = 50, dq=(0.035, -0.035), **kw):
    """(a) Hold the posture of a static solution for T s against an initial perturbation,
    least effort: starts at rest at q + dq (rad) with the muscles settled there for the
    static alpha, ends at the posture at rest.  Initial guess: the static solution (constant
    states and drives).  Returns (Collocation, OCPSolution)."""
    arm = sol.arm
    c = Collocation(arm, N, T, **kw)
    q0 = np.clip(sol.q + np.asarray(dq, float), arm.skeleton.lower, arm.skeleton.upper)
    x0 = c.reduce(arm.steady_state(q0, np.clip(sol.alpha, 0, 1), sol.gamma, sol.gamma))
    xs = c.reduce(sol.state())
    w0 = c.guess(xs, xs, sol.alpha, sol.alpha)
    return c, c.solve(x0, sol.q, w0=w0)


def reach_problem(start: PostureSolution, end: PostureSolution, T: float = 0.8, N: int = 50, **kw):
    """(b) Point-to-point reach from the equilibrium of ``start`` to the posture of ``end``
    in T s, least effort, at rest at both ends.  Initial guess: states and drives
    interpolated between the two static solutions.  Returns (Collocation, OCPSolution)."""
    arm = start.arm
    c = Collocation(arm, N, T, **kw)
    xa, xb = c.reduce(start.state()), c.reduce(end.state())
    w0 = c.guess(xa, xb, start.alpha, end.alpha)
    return c, c.solve(xa, end.q, w0=w0)
