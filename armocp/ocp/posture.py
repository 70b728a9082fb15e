"""Optimal control of the virtual arm with IPOPT: static postures and direct collocation.

Static posture problem (:func:`solve_posture`)
----------------------------------------------
Find constant alpha drives that hold the arm at rest at a target posture (joint angles, or a
hand position in the horizontal plane) with every muscle settled, with a stable equilibrium,
at least effort:

    minimise    sum_i alpha_i^2                     (effort; the sum of squared drives, the
                                                     usual static-optimisation criterion --
                                                     it spreads load over synergists and
                                                     penalises co-contraction)
    over        alpha (n_muscles, in [0, 1]),
                Lce   (n_muscles, fascicle lengths in L0 units, in [0.3, 1.6]),
                q     (nq, rad, in the joint ranges; only for a hand target)
    subject to  F_T,i(Lce_i, Lmt_i(q)) - F_fa,i(alpha_i, Lce_i) = 0   force balance (F0 units;
                                                     settled activation, V = 0:
                                                     ``Muscle.static_force``)
                R(q)^T F_T + tau_limit(q) = 0        torque balance (N m; no gravity: the
                                                     arm is supported)
                p(q) = p_target                      hand target only (m, plane (x, z))
                lambda_min(K_q) >= k_floor           stability and stiffness (N m/rad)

K_q is the static joint stiffness of :mod:`armocp.stiffness` (AD on the same graph,
moment-arm-derivative term included).  The eigenvalue floor is imposed as

- ``"eig2"`` (default for two joints): the smallest eigenvalue of the symmetric 2 x 2 K in
  closed form, lambda_min = (tr K - sqrt((K11 - K22)^2 + 4 K12^2 + eps^2)) / 2 >= k: one
  smooth inequality in N m/rad, concave in K, no extra variables (eps = 1e-6 N m/rad makes
  the root differentiable at isotropy and lowers lambda by at most eps/2).  (The equivalent
  trace(K - kI) >= 0, det(K - kI) >= 0 pair was tried first: the determinant is an
  indefinite quadratic in (N m/rad)^2 and IPOPT stalled near the capacity with it);
- ``"cholesky"`` (any nq): K - k I = L L^T with L lower triangular, diag(L) >= 0, as extra
  variables and nq(nq+1)/2 equalities (a matrix is PSD iff it has such a factor).

k_floor = max(``k_min``, ``stiffness``): ``k_min`` (default 0.05 N m/rad) is a margin that
makes "positive definite" strict and robust to round-off; ``stiffness`` (N m/rad) is the
requirement of the stiffness ladder (a floor on the smallest eigenvalue: the arm resists a
displacement in every direction at least that much).

IPOPT gets exact first and second derivatives from CasADi; the NLP is built once per arm and
target kind and reused with the target and floor as parameters.  What depends on the target
alone (for a joint target: path lengths, moment arms and their derivatives, end-stop torques)
is evaluated once per solve and passed as parameters, and the graph is reduced by common
subexpression elimination, so IPOPT's evaluations (the exact Hessian above all) cost less.
The derivative callbacks (CasADi's own Functions of the NLP) then run as compiled C
(``PostureProblem(..., compiled=True)``, the default): compiled once per machine and problem
kind, cached (:func:`armocp.export.compiled_or_symbolic`), with the same iterations to the
same optimum as CasADi's virtual machine (tested), in less time (measurements:
``docs/performance.md``).  (Checked and not used: lifting the
entries of K_q to variables gives a sparser Hessian but leads IPOPT to the other, costlier,
local family at position B of the ladder.)  A solve that does not end
with a point satisfying every constraint raises :class:`~armocp.errors.SolverError` whose
message gives IPOPT's status and the violated constraints; the flagged
:class:`PostureSolution` is attached as ``error.result``.  Nothing else is returned silently.

The same equilibrium composed of the goals of :mod:`armocp.ocp.goals` (any of them, e.g. an
end-point stiffness or an afferent band, as costs or constraints) is
:class:`armocp.ocp.static.StaticProblem`; it has the recipe's optimum (tested), and the
recipe keeps this NLP for its speed (hoisted target terms, compiled derivatives).
Direct collocation (moving, holding, reaching) is in :mod:`armocp.ocp.transcription` and
the recipes of :mod:`armocp.ocp.recipes`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import checks
from ..errors import ParameterError, SolverError
from ..stiffness import PLANE, static_model
from .solvers import load_ipopt

__all__ = ["solve_posture", "PostureSolution", "PostureProblem", "posture_ladder", "hold_check"]

EIG_EPS = 1e-6       # N m/rad, regularisation of the closed-form eigenvalue
K_MIN = 0.05          # N m/rad, stability margin on the smallest eigenvalue of K_q
LCE_BOUNDS = (0.3, 1.6)  # L0: the fascicle's modelled range (FL, n_f domain)
#: feasibility tolerances of a returned solution
TOL_FORCE = 1e-7      # F0 units, force balance
TOL_TORQUE = 1e-6     # N m, torque balance
TOL_HAND = 1e-6       # m, hand target
TOL_STIFF = 1e-6      # N m/rad, eigenvalue floor
IPOPT_DEFAULTS = {"tol": 1e-9, "constr_viol_tol": 1e-11, "acceptable_tol": 1e-7, "max_iter": 500,
                  "print_level": 0, "linear_solver": "mumps", "sb": "yes"}


@dataclass
class PostureSolution:
    """Result of :func:`solve_posture` (SI units; angles rad).

    ``q`` (rad), ``hand`` (x, z) (m), ``alpha`` (-), ``lce_norm`` (fascicle length in L0), ``force`` (N),
    ``muscle_stiffness`` (N/m), ``joint_stiffness`` K_q (N m/rad), ``eig`` its eigenvalues,
    ``endpoint_stiffness`` K_x (N/m, two-joint arms), ``Ia``, ``II`` (pulses/s, settled, at
    ``gamma``), ``status`` (IPOPT's return status), ``success``, ``iterations``, ``time_s``
    (wall time of the IPOPT call), ``residual`` (max |force balance| in N, max |torque| in
    N m, hand error in m), ``violations`` (constraint name -> amount, only those violated),
    ``objective`` (sum alpha^2), ``k_floor`` (N m/rad)."""

    arm: object = field(repr=False)
    q: np.ndarray
    hand: np.ndarray
    alpha: np.ndarray
    lce_norm: np.ndarray
    force: np.ndarray
    muscle_stiffness: np.ndarray
    joint_stiffness: np.ndarray
    eig: np.ndarray
    endpoint_stiffness: np.ndarray | None
    Ia: np.ndarray
    II: np.ndarray
    gamma: float
    status: str
    success: bool
    iterations: int
    time_s: float
    residual: dict
    violations: dict
    objective: float
    k_floor: float
    target: dict = field(default_factory=dict)
    #: the optimiser's variables at the solution, a warm start for a neighbouring problem
    warm_start: np.ndarray | None = field(default=None, repr=False)

    @property
    def muscles(self):
        return list(self.arm.muscles)

    def inputs(self, gamma=None) -> np.ndarray:
        """The arm's input vector u for this pattern (gamma_stat = gamma_dyn = ``gamma``)."""
        g = self.gamma if gamma is None else gamma
        return self.arm.inputs(np.clip(self.alpha, 0, 1), g, g)

    def state(self, gamma=None) -> np.ndarray:
        """The settled arm state x of this equilibrium, built from the optimised fascicle
        lengths (not a new root solve, so it is exactly the optimised equilibrium)."""
        arm = self.arm
        g = self.gamma if gamma is None else gamma
        x = np.zeros(arm.nx)
        x[: arm.nq] = self.q
        for i, m in enumerate(arm.muscles):
            mus = arm.muscle[m]
            x[arm.layout.muscle_states(m)] = np.asarray(ca.DM(mus.settled_state(float(np.clip(self.alpha[i], 0, 1)),
                                                                   mus.L0 * self.lce_norm[i]))).ravel()
            x[arm.layout.spindle_states(m)] = np.asarray(arm.spindle.settled_state_fun([self.lce_norm[i], g, g])).ravel()
        return x

    def summary(self) -> dict:
        """JSON-ready summary (degrees added for reading: ``q_deg``)."""
        return {
            "status": self.status, "success": self.success, "iterations": self.iterations,
            "time_s": self.time_s, "objective": self.objective, "k_floor_Nm_per_rad": self.k_floor,
            "q_rad": self.q.tolist(), "q_deg": np.degrees(self.q).tolist(), "hand_m": self.hand.tolist(),
            "alpha": dict(zip(self.muscles, self.alpha.tolist())),
            "lce_norm": dict(zip(self.muscles, self.lce_norm.tolist())),
            "force_N": dict(zip(self.muscles, self.force.tolist())),
            "muscle_stiffness_N_per_m": dict(zip(self.muscles, self.muscle_stiffness.tolist())),
            "joint_stiffness_Nm_per_rad": self.joint_stiffness.tolist(), "eig_Nm_per_rad": self.eig.tolist(),
            "endpoint_stiffness_N_per_m": None if self.endpoint_stiffness is None else self.endpoint_stiffness.tolist(),
            "Ia_pps": dict(zip(self.muscles, self.Ia.tolist())), "II_pps": dict(zip(self.muscles, self.II.tolist())),
            "gamma": self.gamma, "residual": self.residual, "violations": self.violations, "target": self.target,
        }


class PostureProblem:
    """The static posture NLP of an arm, built once (see the module docstring).

    ``target``: ``"q"`` (joint angles are parameters) or ``"hand"`` (q are variables and the
    hand (x, z) is a parameter).  ``stability``: ``"eig2"`` (two joints) or ``"cholesky"``.
    Parameters of the NLP: p = [target (nq or 2), hoisted target-only subexpressions, k_floor
    (N m/rad)]; :meth:`solve` fills them.  ``compiled``: IPOPT's derivative callbacks as
    compiled C (module docstring); ``self.compiled`` says whether they are.
    """

    def __init__(self, arm, target: str = "q", stability: str | None = None, ipopt: dict | None = None,
                 maximise: bool = False, compiled: bool = True):
        if target not in ("q", "hand"):
            raise ParameterError(f"target kind {target!r}; expected 'q' or 'hand'")
        if target == "hand" and arm.nq != 2:
            raise ParameterError(f"a hand target in the plane fixes the posture of a two-joint arm only; "
                                 f"this arm has {arm.nq} joints {arm.joints}")
        stability = stability or ("eig2" if arm.nq == 2 else "cholesky")
        if stability not in ("eig2", "cholesky") or (stability == "eig2" and arm.nq != 2):
            raise ParameterError(f"stability form {stability!r}; expected 'cholesky', or 'eig2' for two joints")
        self.arm, self.target, self.stability = arm, target, stability
        nq, nm = arm.nq, len(arm.muscles)
        # the static model's own symbols and expressions (built once per arm)
        sm = static_model(arm)
        q, a, l = sm.symbols
        e = sm.exprs
        kf = ca.SX.sym("k_floor")
        # maximise=True: the floor is a variable and the objective is -floor (the largest
        # smallest eigenvalue the muscles can reach at this posture: the stiffness capacity)
        self.maximise = bool(maximise)
        if target == "q":
            ptar, qvar = q, ca.SX(0, 1)
        else:
            ptar, qvar = ca.SX.sym("target", 2), q
        K = e["Kq"]
        groups = [("force balance", e["r"], 0.0, 0.0, "F0"),
                  ("torque balance", e["tau"], 0.0, 0.0, "N m")]
        if target == "hand":
            groups.append(("hand position", e["p"] - ptar, 0.0, 0.0, "m"))
        Lvar = ca.SX(0, 1)
        if stability == "eig2":
            # closed-form smallest eigenvalue of the symmetric 2 x 2 K (concave in K, in
            # N m/rad: better scaled than det(K - k I) >= 0); eps regularises the square root
            # at isotropy, where it would not be differentiable (it lowers lambda by <= eps/2)
            lam = 0.5 * (ca.trace(K) - ca.sqrt((K[0, 0] - K[1, 1]) ** 2 + 4 * K[0, 1] ** 2 + EIG_EPS ** 2))
            groups.append(("smallest eigenvalue of K_q - floor", lam - kf, 0.0, ca.inf, "N m/rad"))
        else:
            idx = [(i, j) for i in range(nq) for j in range(i + 1)]
            Lvar = ca.SX.sym("L", len(idx))
            Lm = ca.SX.zeros(nq, nq)
            for k, (i, j) in enumerate(idx):
                Lm[i, j] = Lvar[k]
            D = K - kf * ca.SX.eye(nq) - ca.mtimes(Lm, Lm.T)
            groups.append(("stiffness factor K - k I = L L^T", ca.vertcat(*[D[i, j] for i, j in idx]), 0.0, 0.0,
                           "N m/rad"))
        self._lidx = [] if stability == "eig2" else [(i, j) for i in range(nq) for j in range(i + 1)]
        kvar = kf if self.maximise else ca.SX(0, 1)
        w = ca.vertcat(a, l, qvar, Lvar, kvar)
        self.n_alpha, self.n_lce, self.n_q, self.n_L = nm, nm, qvar.numel(), Lvar.numel()
        g = ca.vertcat(*[gr[1] for gr in groups])
        self.groups = []
        k0 = 0
        for name, expr, lo, hi, unit in groups:
            n = expr.numel()
            self.groups.append((name, slice(k0, k0 + n), lo, hi, unit))
            k0 += n
        self.lbg = np.concatenate([np.full(gr[1].numel(), gr[2]) for gr in groups])
        self.ubg = np.concatenate([np.full(gr[1].numel(), gr[3]) for gr in groups])
        lbx = [np.zeros(nm), np.full(nm, LCE_BOUNDS[0])]
        ubx = [np.ones(nm), np.full(nm, LCE_BOUNDS[1])]
        if target == "hand":
            lbx.append(arm.skeleton.lower)
            ubx.append(arm.skeleton.upper)
        if self.n_L:
            lo = np.full(self.n_L, -np.inf)
            lo[[k for k, (i, j) in enumerate(self._lidx) if i == j]] = 0.0
            lbx.append(lo)
            ubx.append(np.full(self.n_L, np.inf))
        if self.maximise:
            lbx.append([-1e4])
            ubx.append([1e4])
        self.lbx, self.ubx = np.concatenate(lbx), np.concatenate(ubx)
        # effort: sum of squared drives; the capacity problem keeps a small effort term so
        # that its alpha (not unique at the optimum) is well defined
        f = -kf + 1e-3 * ca.sumsqr(a) if self.maximise else ca.sumsqr(a)
        # Everything that depends on the target alone (for a joint target: the paths' lengths,
        # moment arms and their derivatives, the end-stop torques -- about two thirds of the
        # constraint graph) is computed once per solve by ``self._hoist`` and enters the NLP as
        # parameters, instead of at every IPOPT evaluation of g, its Jacobian and the
        # Hessian (casadi.extract_parametric; the same expressions, evaluated fewer times).
        (f, g), hsym, hval = ca.extract_parametric([f, g], ptar)
        hsym, hval = ca.vertcat(*hsym), ca.vertcat(*hval)
        self._hoist = ca.Function("hoist", [ptar], [hval])
        p = ca.vertcat(ptar, hsym) if self.maximise else ca.vertcat(ptar, hsym, kf)
        opts = {"ipopt": dict(IPOPT_DEFAULTS, **(ipopt or {})), "print_time": False, "oracle_options": {"cse": True}}
        nlp = {"x": w, "p": p, "f": f, "g": g}
        load_ipopt()
        self.solver = ca.nlpsol(f"posture_{target}", "ipopt", nlp, opts)
        self.compiled = False
        if compiled:
            derivatives = self._compiled_derivatives()
            if derivatives:
                self.solver = ca.nlpsol(f"posture_{target}", "ipopt", nlp, dict(opts, **derivatives))
        #: IPOPT calls and iterations made with this problem so far (failed starts included)
        self.ipopt_calls, self.ipopt_iterations = 0, 0
        self._npost = 2 * nm + self.n_q
        self._post = ca.Function("post", [ca.vertcat(a, l, qvar), ptar], [q, e["p"], e["F"], e["k"], K, e["Kx"], e["tau"], e["r"]])
        self._ee = ca.Function("fk_plane", [qvar], [e["p"]]) if target == "hand" else None

    def _compiled_derivatives(self) -> dict:
        """IPOPT's derivative callbacks of this problem (objective gradient, constraint
        Jacobian, Lagrangian Hessian) -- CasADi's own SX Functions from the solver just built,
        so that the arithmetic is the same -- compiled to C once per machine
        (:func:`armocp.export.compiled_or_symbolic`): options for ``nlpsol``, or none (CasADi's
        own, with a warning) when there is no compiler.  Compiled, the function evaluations
        (a large share of IPOPT's time in the virtual machine) are cheaper and the iterations
        the same.  Functions built anew from the same expressions differ from CasADi's in
        rounding, enough to take IPOPT along another path: hence CasADi's own (measurements:
        ``docs/performance.md``)."""
        from ..export import compiled_or_symbolic

        names = ("nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
        kind = f"{self.target}_{self.stability}" + ("_capacity" if self.maximise else "")
        fns, self.compiled = compiled_or_symbolic([self.solver.get_function(n) for n in names],
                                                  f"armocp_{self.arm.config or 'custom'}_posture_{kind}",
                                                  "posture-problem derivatives")
        return dict(zip(("grad_f", "jac_g", "hess_lag"), fns)) if self.compiled else {}

    # ------------------------------------------------------------------ helpers
    def initial_guess(self, q0, alpha0=0.3) -> np.ndarray:
        """w0: alpha0 everywhere (0.3: above the first recruitment thresholds, where the
        forces respond to alpha), fascicles settled at q0 (rad), Cholesky factor of K - k I."""
        from ..stiffness import static_state

        arm = self.arm
        q0 = np.clip(np.asarray(q0, float), arm.skeleton.lower, arm.skeleton.upper)
        a0 = np.full(len(arm.muscles), alpha0)
        l0 = static_state(arm, q0, a0)
        parts = [a0, l0]
        if self.target == "hand":
            parts.append(q0)
        if self.n_L:
            parts.append(np.array([1.0 if i == j else 0.0 for i, j in self._lidx]))
        if self.maximise:
            parts.append([0.0])
        return np.concatenate(parts)

    def ik_guess(self, hand) -> np.ndarray:
        """Joint angles (rad) on a grid over the joint ranges whose hand (x, z) is nearest."""
        arm = self.arm
        lo, hi = arm.skeleton.lower, arm.skeleton.upper
        g = np.meshgrid(*[np.linspace(a + 0.05, b - 0.05, 41) for a, b in zip(lo, hi)], indexing="ij")
        Q = np.vstack([gi.ravel() for gi in g])
        fk = arm.skeleton.frame_position("hand").map(Q.shape[1])
        P = np.asarray(fk(Q))[list(PLANE)]
        i = int(np.argmin(np.sum((P - np.asarray(hand, float).reshape(2, 1)) ** 2, axis=0)))
        return Q[:, i]

    def solve(self, target, k_floor: float, w0=None, gamma: float = 0.3) -> PostureSolution:
        arm = self.arm
        target = np.asarray(target, float).ravel()
        p = np.concatenate([target, np.asarray(self._hoist(target)).ravel()] + ([] if self.maximise else [[k_floor]]))
        starts = [w0]
        if w0 is None:
            # default starts: alpha = 0.3 everywhere, then 0.6 and 0.15 if IPOPT fails from it
            # (built only when needed: each settles every fascicle by a root solve)
            q0 = target if self.target == "q" else self.ik_guess(target)
            starts = (self.initial_guess(q0, a0) for a0 in (0.3, 0.6, 0.15))
        elapsed = 0.0  # s, in the IPOPT calls only (not in building the starts)
        for w0 in starts:
            t0 = time.perf_counter()
            sol = self.solver(x0=w0, p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
            elapsed += time.perf_counter() - t0
            st = self.solver.stats()
            self.ipopt_calls += 1
            self.ipopt_iterations += int(st.get("iter_count", 0))
            if st.get("success", False):
                break
        w = np.asarray(sol["x"]).ravel()
        g = np.asarray(sol["g"]).ravel()
        if self.maximise:
            k_floor = float(w[-1])
        q, hand, F, k, K, Kx, tau, r = (np.asarray(v) for v in self._post(w[:self._npost], target))
        q, hand, F, k, tau, r = (v.ravel() for v in (q, hand, F, k, tau, r))
        nm = len(arm.muscles)
        alpha, lce = w[:nm], w[nm:2 * nm]
        violations = {}
        for name, sl, lo, hi, unit in self.groups:
            v = g[sl]
            amount = float(max(np.max(lo - v, initial=0.0), np.max(v - hi, initial=0.0)))
            tol = {"force balance": TOL_FORCE, "torque balance": TOL_TORQUE, "hand position": TOL_HAND}.get(name, TOL_STIFF)
            if amount > tol:
                violations[name] = {"amount": amount, "unit": unit, "values": v.tolist()}
        eig = np.linalg.eigvalsh(K)
        if eig[0] < k_floor - TOL_STIFF and "stiffness" not in " ".join(violations):
            violations["smallest eigenvalue of K_q"] = {"amount": float(k_floor - eig[0]), "unit": "N m/rad",
                                                        "values": eig.tolist()}
        status = st.get("return_status", "unknown")
        success = bool(st.get("success", False)) and not violations
        F0 = np.array([arm.muscle[m].F0 for m in arm.muscles])
        from .. import spindle

        Ia, II = spindle.settled(np.clip(lce, 0.3, None), gamma, gamma,
                                 params=arm.spindle.name if arm.spindle.name != "custom" else "mileusnic2006",
                                 gamma_form=arm.gamma_form)
        tgt = {"kind": self.target, "value": target.tolist(), "unit": "rad" if self.target == "q" else "m"}
        res = PostureSolution(
            arm=arm, q=q, hand=hand, alpha=alpha, lce_norm=lce, force=F, muscle_stiffness=k, joint_stiffness=K,
            eig=eig, endpoint_stiffness=Kx if arm.nq == 2 else None, Ia=np.atleast_1d(Ia), II=np.atleast_1d(II),
            gamma=float(gamma), status=status, success=success, iterations=int(st.get("iter_count", -1)),
            time_s=elapsed,
            residual={"force_N": float(np.max(np.abs(r * F0))), "torque_Nm": float(np.max(np.abs(tau))),
                      "hand_m": float(np.linalg.norm(hand - target)) if self.target == "hand" else 0.0},
            violations=violations, objective=float(sol["f"]), k_floor=float(k_floor), target=tgt)
        if not success:
            what = "; ".join(f"{n} violated by {v['amount']:.3g} {v['unit']}" for n, v in violations.items()) \
                or "no constraint violated at the last iterate, but IPOPT did not converge"
            hint = ""
            if "hand position" in violations:
                hint = (f" (hand target (x, z) = {target.round(4).tolist()} m is not reachable: nearest reached "
                        f"{hand.round(4).tolist()} m, {np.linalg.norm(hand - target):.4f} m away)")
            elif any(n.startswith("stiffness") or n.startswith("smallest") for n in violations):
                hint = (f" (required smallest joint-stiffness eigenvalue {k_floor:g} N m/rad; reached "
                        f"{eig[0]:.4g} N m/rad with alpha = {np.round(alpha, 3).tolist()})")
            err = SolverError(f"posture problem not solved: IPOPT status {status!r} after {res.iterations} "
                              f"iterations; {what}{hint}{checks.smooth_hint(arm)}")
            err.result = res
            raise err
        return res


def _problem(arm, target, stability, ipopt, maximise=False):
    key = ("posture problem", target, stability, tuple(sorted((ipopt or {}).items())), maximise)
    return arm.derived(key, lambda: PostureProblem(arm, target, stability, ipopt, maximise))


def stiffness_capacity(arm, q_target=None, *, hand=None, gamma: float = 0.3, stability: str | None = None,
                       ipopt: dict | None = None) -> PostureSolution:
    """The largest smallest eigenvalue of K_q (N m/rad) that any alpha in [0, 1] reaches at
    the target while holding it in equilibrium: ``result.k_floor``, with the pattern that
    does it.  Same constraints as :func:`solve_posture`, objective -lambda_min (plus
    1e-3 sum alpha^2 to make the pattern unique).  A posture that cannot be held stably
    at all raises :class:`~armocp.errors.SolverError` (capacity < 0 is reported there)."""
    if (q_target is None) == (hand is None):
        raise ParameterError("give exactly one of q_target (rad) or hand=(x, z) (m)")
    kind = "q" if q_target is not None else "hand"
    prob = _problem(arm, kind, stability, ipopt, maximise=True)
    target = arm.joint_vector(q_target) if kind == "q" else np.asarray(hand, float).ravel()
    sol = prob.solve(target, 0.0, gamma=gamma)
    if sol.k_floor <= 0:
        err = SolverError(f"no alpha in [0, 1] holds the target {target.round(4).tolist()} "
                          f"({'rad' if kind == 'q' else 'm'}) in a stable equilibrium: the largest smallest "
                          f"eigenvalue of K_q is {sol.k_floor:.4g} N m/rad")
        err.result = sol
        raise err
    return sol


def solve_posture(arm, q_target=None, *, hand=None, stiffness: float | None = None, gamma: float = 0.3,
                  k_min: float = K_MIN, stability: str | None = None, w0=None, ipopt: dict | None = None
                  ) -> PostureSolution:
    """Least-effort constant alpha holding ``arm`` at rest at a target (module docstring).

    ``q_target``: joint angles (rad; sequence or {joint: rad}); or ``hand``: the hand's (x, z)
    in the thorax frame (m, horizontal plane; two-joint arms).  ``stiffness``: required
    smallest eigenvalue of K_q (N m/rad; ``None``: stability margin ``k_min`` only).
    ``gamma``: fusimotor drive (gamma_stat = gamma_dyn) for the reported settled Ia, II
    (the spindles do not act on the mechanics).  ``w0``: initial guess (e.g.
    ``previous.warm_start``) -- by default alpha = 0.3 for every muscle with the fascicles settled
    at the target, then 0.6 and 0.15 if IPOPT fails from it.
    Raises :class:`~armocp.errors.SolverError` (with ``.result``) if not solved.
    """
    if (q_target is None) == (hand is None):
        raise ParameterError("give exactly one of q_target (rad) or hand=(x, z) (m)")
    if stiffness is not None and not (isinstance(stiffness, (int, float)) and math.isfinite(stiffness)
                                      and stiffness >= 0):
        raise ParameterError(f"stiffness = {stiffness!r} N m/rad; expected a non-negative number")
    if not (isinstance(k_min, (int, float)) and k_min > 0):
        raise ParameterError(f"k_min = {k_min!r} N m/rad; expected a positive margin")
    k_floor = max(k_min, stiffness or 0.0)
    if q_target is not None:
        prob = _problem(arm, "q", stability, ipopt)
        target = arm.joint_vector(q_target)
    else:
        prob = _problem(arm, "hand", stability, ipopt)
        target = np.asarray(hand, float).ravel()
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ParameterError(f"hand target {hand!r}: expected two finite numbers (x, z) in m")
    sol = prob.solve(target, k_floor, w0=w0, gamma=gamma)
    sol.warm_start = np.concatenate([sol.alpha, sol.lce_norm] + ([sol.q] if prob.target == "hand" else []) +
                            ([_chol_guess(sol.joint_stiffness, k_floor, prob)] if prob.n_L else []))
    return sol


def _chol_guess(K, k, prob):
    try:
        L = np.linalg.cholesky(K - k * np.eye(K.shape[0]))
    except np.linalg.LinAlgError:
        L = np.eye(K.shape[0])
    return np.array([L[i, j] for i, j in prob._lidx])


def posture_ladder(arm, q_target=None, *, hand=None, fractions=(0.2, 0.35, 0.5, 0.65, 0.8, 0.95),
                   levels=None, gamma: float = 0.3, **kw) -> dict:
    """A base pattern and patterns of increasing stiffness holding the same equilibrium.

    Pattern j is :func:`solve_posture` with the smallest eigenvalue of K_q at least
    ``levels[j]`` (N m/rad); by default ``levels = fractions * capacity``, where the capacity
    is :func:`stiffness_capacity` at the target (so every rung is reachable by construction
    of its definition, and a fraction > 1 is an unreachable stiffness).  Pattern 0 is the
    base.  Each pattern is the best of several IPOPT starts (see the code: the problem is
    not convex).  Returns a dict with ``patterns``
    (list of :class:`PostureSolution`), ``levels`` (N m/rad), ``capacity`` (N m/rad or None),
    ``time_s`` (wall time of all IPOPT calls, capacity included), ``ipopt_calls`` and
    ``ipopt_iterations`` (all IPOPT calls and their iterations, capacity and discarded starts
    included)."""
    kind = "q" if hand is None else "hand"
    probs = [_problem(arm, kind, kw.get("stability"), kw.get("ipopt"), maximise=m) for m in (True, False)]
    counts0 = [(pr.ipopt_calls, pr.ipopt_iterations) for pr in probs]
    capsol = stiffness_capacity(arm, q_target, hand=hand, gamma=gamma,
                                **{k: v for k, v in kw.items() if k in ("stability", "ipopt")})
    cap = capsol.k_floor
    t_ipopt = capsol.time_s
    if levels is None:
        levels = [f * cap for f in fractions]
    # The problem is not convex: the six muscles offer families of patterns (e.g. the
    # mono- or the bi-articular elbow extensor), and IPOPT finds a local optimum.  Each
    # rung is solved from three starts -- the previous rung, the capacity pattern (feasible
    # for every rung: its lambda_min = capacity >= level) and the default start -- and the
    # least effort kept; then a backward pass restarts each rung from the next one and keeps
    # that if it is better.  This is a heuristic for the global optimum, not a proof; it
    # makes the ladder consistent (one family along it) where single starts switched.
    # The backward pass carries down a family first found at a higher rung, so it skips
    # rung j when rung j + 1 is (still) the optimum IPOPT reached from rung j itself: the
    # restart would only retrace that family (on problems/stiffness_ladder.toml no such
    # restart ever improved a rung; skipping them saves an eighth of the IPOPT iterations).
    wcap = np.concatenate([capsol.alpha, capsol.lce_norm] + ([capsol.q] if hand is not None else []))
    prob = probs[1]
    if prob.n_L:
        wcap = np.concatenate([wcap, _chol_guess(capsol.joint_stiffness, 0.0, prob)])

    def best(level, starts):
        """The least-effort solution over the starts, and the objective reached from each
        start (None where IPOPT failed)."""
        nonlocal t_ipopt
        found, last_err, reached = None, None, []
        for w0 in starts:
            try:
                sol = solve_posture(arm, q_target, hand=hand, stiffness=float(level), gamma=gamma, w0=w0, **kw)
            except SolverError as exc:
                t_ipopt += exc.result.time_s
                last_err = exc
                reached.append(None)
                continue
            t_ipopt += sol.time_s
            reached.append(sol.objective)
            if found is None or sol.objective < found.objective - 1e-12 * abs(found.objective):
                found = sol
        if found is None:
            raise last_err
        return found, reached

    # from_below[j]: the start at pattern j - 1 reached pattern j (the same optimum: objective
    # within 1e-9 relative)
    out, from_below = [], []
    for lev in levels:
        starts = ([out[-1].warm_start] if out else []) + [wcap, None]
        sol, reached = best(lev, starts)
        from_below.append(bool(out) and reached[0] is not None
                          and reached[0] <= sol.objective + 1e-9 * abs(sol.objective))
        out.append(sol)
    for j in range(len(out) - 2, -1, -1):
        if from_below[j + 1]:
            continue
        cand, _ = best(levels[j], [out[j + 1].warm_start])
        if cand.objective < out[j].objective - 1e-9 * abs(out[j].objective):
            out[j] = cand
            from_below[j] = False  # a new pattern at j: rung j - 1 is restarted from it
    calls = sum(pr.ipopt_calls - c for pr, (c, _) in zip(probs, counts0))
    iters = sum(pr.ipopt_iterations - i for pr, (_, i) in zip(probs, counts0))
    return {"patterns": out, "levels": [float(v) for v in levels], "capacity": cap, "time_s": t_ipopt,
            "ipopt_calls": calls, "ipopt_iterations": iters}


def hold_check(sol: PostureSolution, dq=(0.035, -0.035), t_end: float = 10.0, dt: float = 0.01, arm=None,
               rtol: float = 1e-7, atol: float = 1e-9, tolerance: float = 1e-3) -> dict:
    """Forward-simulate a posture from a perturbed state and report how it settles.

    Starts at rest at q + ``dq`` (rad) with every muscle and spindle settled there for the
    pattern's alpha (a whole-state perturbation), simulates ``t_end`` s with CVODES on the
    same (smooth) arm the optimiser used (so the equilibrium is exactly the optimised one),
    and returns ``hand_error_m`` (final distance from the solution's hand point, m),
    ``q_error_rad``, ``settling_time_s`` (from when on the hand stays within ``tolerance`` m;
    None if it is not within at the end), ``max_excursion_m``, ``max_speed`` (rad/s at the
    end) and the simulation ``result``."""
    from ..simulation import simulate

    arm = arm or sol.arm
    q0 = np.clip(sol.q + np.asarray(dq, float), arm.skeleton.lower, arm.skeleton.upper)
    a = np.clip(sol.alpha, 0, 1)
    x0 = arm.steady_state(q0, a, sol.gamma, sol.gamma)
    res = simulate(arm, t_end, u=sol.inputs(), x0=x0, dt=dt, rtol=rtol, atol=atol)
    qf = np.array([res[f"{j}.q"][-1] for j in arm.joints])
    err = np.hypot(res["hand.x"] - sol.hand[0], res["hand.z"] - sol.hand[1])
    outside = np.nonzero(err > tolerance)[0]
    settle = 0.0 if len(outside) == 0 else (float(res.t[outside[-1] + 1]) if outside[-1] + 1 < len(err) else None)
    return {"hand_error_m": float(err[-1]), "q_error_rad": (qf - sol.q).tolist(), "settling_time_s": settle,
            "max_excursion_m": float(err.max()),
            "max_speed": float(max(abs(res[f"{j}.qdot"][-1]) for j in arm.joints)), "result": res}
