"""Muscle, joint and end-point stiffness of the virtual arm at a steady state, by AD.

All three come from the arm's own graph (``arm.paths.lmt_expr``, ``Muscle.static_force``,
``skeleton.frame_position``) by CasADi's automatic differentiation; nothing is
differentiated numerically.

Static (settled) state
----------------------
At constant alpha every activation filter is settled (``Muscle.settled_state``), the fascicle
is at rest (V = 0) and its force equals the tendon's:

    r_i(q, Lce_i, alpha_i) = F_T,i(Lce_i, Lmt_i(q)) - F_fa,i(alpha_i, Lce_i) = 0      (N)

Muscle stiffness (N/m) is the derivative of the tendon force along that balance with the
activation held settled at alpha (it still depends on Lce through n_f, Brown's "settled
activation"): by the implicit-function theorem

    k_i = dF_T/dLmt - dF_T/dLce (dr/dLmt) / (dr/dLce) = kT kCE / (kT + kCE),

the series combination of tendon (kT) and fascicle (kCE) stiffness (``Muscle.static_stiffness``).

Joint stiffness (N m/rad), K_q = -d tau/dq along the balance, with
tau(q) = R(q)^T F_T + tau_limit(q) and R = -dLmt/dq:

    K_q = R^T diag(k) R  +  sum_i F_i d^2Lmt_i/dq^2  -  d tau_limit/dq
          (muscle term)     (moment-arm derivative,    (joint end stops)
                             "geometric" term)

It is computed in one piece as the total derivative -(d tau/dq + d tau/dLce dLce/dq) with
dLce/dq = -(dr/dLce)^-1 dr/dq, and also returned split into those three terms.  K_q is
symmetric (every term is a Hessian or a Gram matrix).

End-point stiffness (N/m) in the horizontal plane: the hand coordinates are p = (x, z) of
the thorax frame (x anterior, z lateral; y is vertical and the shoulder axis; with two joints
the hand moves on a surface that (x, z) parameterise away from the elbow singularity).  With
J = dp/dq and the hand force the arm exerts F = J^-T tau (N; zero at an unloaded equilibrium),

    K_x = -dF/dx = J^-T (K_q + sum_k F_k d^2p_k/dq^2) J^-1.

The stiffness ellipse is {K_x d : |d| = 1 m} drawn per unit displacement: semi-axes are the
eigenvalues of (the symmetric part of) K_x along its eigenvectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .arm import limit_torque
from .errors import ParameterError

__all__ = ["StaticModel", "static_model", "muscle_stiffness", "joint_stiffness", "endpoint_stiffness",
           "Ellipse", "stiffness_ellipse", "static_state"]

#: horizontal-plane hand coordinates (indices into the thorax-frame position)
PLANE = (0, 2)
PLANE_NAMES = ("x", "z")


class StaticModel:
    """Symbolic static (settled, V = 0) quantities of an arm, as casadi Functions.

    Inputs of every Function: ``q`` (nq, rad), ``alpha`` (n_muscles, -), ``lce_norm`` (n_muscles,
    **L0 units**, i.e. Lce/Lce0; the scaling the optimiser sees).  Functions:

    - ``residual(q, alpha, lce_norm) -> r`` (n_muscles, F0 units): F_tendon - F_fascicle
    - ``torque(q, alpha, lce_norm) -> tau`` (nq, N m): R^T F_T + limit torques
    - ``stiffness(q, alpha, lce_norm) -> (k, Kq, Kq_muscle, Kq_geometric, Kq_limits, F, lmt, R)``
    - ``endpoint(q, alpha, lce_norm) -> (p, J, F_hand, Kx)``: hand (x, z) (m), Jacobian (m/rad),
      hand force (N), end-point stiffness (N/m)

    and :meth:`expressions` for the same quantities on the caller's symbols (``exprs`` holds
    them on the model's own ``symbols``).
    """

    def __init__(self, arm):
        self.arm = arm
        nq, nm = arm.nq, len(arm.muscles)
        self.nq, self.nm = nq, nm
        q, a, l = ca.SX.sym("q", nq), ca.SX.sym("alpha", nm), ca.SX.sym("lce", nm)
        e = self.expressions(q, a, l)
        #: the symbols (q, alpha, lce) and :meth:`expressions` on them, kept so that problems on
        #: the same quantities (the posture NLPs of armocp.ocp) need not rebuild the graph
        self.symbols, self.exprs = (q, a, l), e
        self.residual = ca.Function("static_residual", [q, a, l], [e["r"]], ["q", "alpha", "lce_norm"], ["r"])
        self.torque = ca.Function("static_torque", [q, a, l], [e["tau"]], ["q", "alpha", "lce_norm"], ["tau"])
        names = ["k", "Kq", "Kq_muscle", "Kq_geometric", "Kq_limits", "F", "lmt", "R"]
        self.stiffness = ca.Function("static_stiffness", [q, a, l], [e[n] for n in names],
                                     ["q", "alpha", "lce_norm"], names)
        names = ["p", "J", "F_hand", "Kx"]
        self.endpoint = ca.Function("static_endpoint", [q, a, l], [e[n] for n in names],
                                    ["q", "alpha", "lce_norm"], names)
        # K_q and K_x alone, for problems that constrain them: the derivatives of a call
        # cover every output of the function called, so the many-output functions above
        # would make an NLP's Hessian compute all of them
        self.joint_stiffness = ca.Function("static_Kq", [q, a, l], [e["Kq"]], ["q", "alpha", "lce_norm"], ["Kq"])
        self.endpoint_stiffness = ca.Function("static_Kx", [q, a, l], [e["Kx"]], ["q", "alpha", "lce_norm"], ["Kx"])

    def expressions(self, q, alpha, lce) -> dict:
        """The static quantities as expressions of the given (SX) q (rad), alpha (-), lce (L0).

        Keys: ``lmt`` (m), ``R`` (m), ``F`` tendon force (N), ``F_fa`` fascicle force (N),
        ``r`` (F0), ``tau`` (N m), ``k`` (N/m), ``Kq`` and its parts ``Kq_muscle``,
        ``Kq_geometric``, ``Kq_limits`` (N m/rad), ``p`` hand (x, z) (m), ``J`` (m/rad),
        ``F_hand`` (N), ``Kx`` (N/m).
        """
        arm = self.arm
        sk = arm.skeleton
        lmt = arm.paths.lmt_expr(q)
        R = -ca.jacobian(lmt, q)
        F_T, F_fa, r, L0s = [], [], [], []
        for i, m in enumerate(arm.muscles):
            mus = arm.muscle[m]
            ffa, ften = mus.static_force(alpha[i], mus.L0 * lce[i], lmt[i])
            F_T.append(ften)
            F_fa.append(ffa)
            r.append((ften - ffa) / mus.F0)
            L0s.append(mus.L0)
        F = ca.vertcat(*F_T)
        r = ca.vertcat(*r)
        tau_lim = limit_torque(q, sk.lower, sk.upper)
        tau = ca.mtimes(R.T, F) + tau_lim
        # total derivative along the balance r = 0 (implicit-function theorem); dr/dlce is
        # diagonal (each muscle's balance involves only its own fascicle)
        dr_dl = ca.diag(ca.jacobian(r, lce))
        dl_dq = -ca.jacobian(r, q) / ca.repmat(dr_dl, 1, self.nq)
        Kq = -(ca.jacobian(tau, q) + ca.mtimes(ca.jacobian(tau, lce), dl_dq))
        Kq = 0.5 * (Kq + Kq.T)  # symmetric in exact arithmetic; remove round-off asymmetry
        # muscle stiffness dF_T/dLmt along the balance (N/m), Muscle.static_stiffness
        k = []
        for i, m in enumerate(arm.muscles):
            mus = arm.muscle[m]
            k.append(mus.static_stiffness(alpha[i], mus.L0 * lce[i], lmt[i]))
        k = ca.vertcat(*k)
        Kq_muscle = ca.mtimes(ca.mtimes(R.T, ca.diag(k)), R)
        Kq_geom = ca.SX.zeros(self.nq, self.nq)
        for i in range(self.nm):
            Kq_geom = Kq_geom + F[i] * ca.hessian(lmt[i], q)[0]
        Kq_lim = -ca.jacobian(tau_lim, q)
        # end point in the horizontal plane
        p3 = sk.frame_position("hand")(q)
        p = ca.vertcat(p3[PLANE[0]], p3[PLANE[1]])
        J = ca.jacobian(p, q)
        if self.nq == 2:
            Jinv = ca.inv(J)
            F_hand = ca.mtimes(Jinv.T, tau)
            Kgeo = ca.SX.zeros(2, 2)
            for kk in range(2):
                Kgeo = Kgeo + F_hand[kk] * ca.hessian(p[kk], q)[0]
            Kx = ca.mtimes(ca.mtimes(Jinv.T, Kq + Kgeo), Jinv)
            Kx = 0.5 * (Kx + Kx.T)
        else:
            # three joints, two plane coordinates: the end point does not fix the posture;
            # K_x of a redundant arm needs a choice (e.g. the forearm held) -- not defined here
            F_hand = ca.SX.nan(2, 1)
            Kx = ca.SX.nan(2, 2)
        return {"lmt": lmt, "R": R, "F": F, "F_fa": ca.vertcat(*F_fa), "r": r, "tau": tau, "k": k,
                "Kq": Kq, "Kq_muscle": Kq_muscle, "Kq_geometric": Kq_geom, "Kq_limits": Kq_lim,
                "p": p, "J": J, "F_hand": F_hand, "Kx": Kx}


def static_model(arm) -> StaticModel:
    """The (cached) :class:`StaticModel` of ``arm``."""
    return arm.derived(StaticModel, lambda: StaticModel(arm))


def static_state(arm, q, alpha) -> np.ndarray:
    """Settled fascicle lengths (L0 units) of every muscle at joint angles q (rad) and
    constant alpha (-), each from ``Muscle.steady_state`` (a bracketing root solve)."""
    q = arm.joint_vector(q)
    a = arm.muscle_vector("alpha", alpha)
    lmt = arm.lmt(q)
    return np.array([arm.muscle[m].steady_state(a[i], lmt[i])["Lce_norm"] for i, m in enumerate(arm.muscles)])


def _evaluate(arm, q, alpha, lce):
    q = arm.joint_vector(q)
    a = arm.muscle_vector("alpha", alpha)
    lce = static_state(arm, q, a) if lce is None else np.asarray(lce, float).ravel()
    if lce.shape != (len(arm.muscles),):
        raise ParameterError(f"lce_norm has {lce.size} values; expected one per muscle {arm.muscles} (Lce/L0)")
    return q, a, lce


def muscle_stiffness(arm, q, alpha, lce_norm=None) -> np.ndarray:
    """Muscle stiffness dF/dLmt (N/m), one per muscle, at the settled state at q (rad) and
    alpha (-).  ``lce_norm`` (fascicle lengths Lce/L0) skips the root solve when the balance is already known."""
    q, a, lce = _evaluate(arm, q, alpha, lce_norm)
    return np.asarray(static_model(arm).stiffness(q, a, lce)[0]).ravel()


def joint_stiffness(arm, q, alpha, lce_norm=None, parts: bool = False):
    """Joint stiffness K_q = -d tau/dq (nq x nq, N m/rad) at the settled state at q (rad),
    alpha (-).  ``parts=True`` returns a dict with ``Kq`` and its ``muscle``, ``geometric``
    (moment-arm derivative) and ``limits`` terms, the muscle stiffnesses ``k`` (N/m) and the
    net torque ``tau`` (N m; zero at an equilibrium)."""
    q, a, lce = _evaluate(arm, q, alpha, lce_norm)
    sm = static_model(arm)
    out = [np.asarray(v) for v in sm.stiffness(q, a, lce)]
    if not parts:
        return out[1]
    return {"Kq": out[1], "muscle": out[2], "geometric": out[3], "limits": out[4], "k": out[0].ravel(),
            "F": out[5].ravel(), "tau": np.asarray(sm.torque(q, a, lce)).ravel(), "lce_norm": lce}


def endpoint_stiffness(arm, q, alpha, lce_norm=None) -> dict:
    """End-point stiffness at the hand in the horizontal plane (x, z): dict with ``Kx``
    (2 x 2, N/m), ``J`` (2 x nq, m/rad), ``p`` hand (x, z) (m), ``F_hand`` (N, the force the
    arm exerts; zero at an unloaded equilibrium) and ``ellipse`` (:class:`Ellipse`)."""
    if arm.nq != 2:
        raise ParameterError(f"end-point stiffness in the plane needs a two-joint arm; this arm has "
                             f"{arm.nq} joints {arm.joints} (lock the forearm: config 'va6')")
    q, a, lce = _evaluate(arm, q, alpha, lce_norm)
    p, J, Fh, Kx = (np.asarray(v) for v in static_model(arm).endpoint(q, a, lce))
    return {"Kx": Kx, "J": J, "p": p.ravel(), "F_hand": Fh.ravel(), "ellipse": stiffness_ellipse(Kx)}


@dataclass
class Ellipse:
    """Stiffness ellipse of a 2 x 2 stiffness (N/m): eigenvalues ``major`` >= ``minor``
    (N/m, of the symmetric part), ``angle`` (rad, of the major axis from the first plane axis
    towards the second), ``eigvecs`` (columns), ``area`` (pi major minor, N^2/m^2),
    ``anisotropy`` major/minor, ``asymmetry`` |K - K^T|/|K| (curl; 0 for a conservative field)."""

    major: float
    minor: float
    angle: float
    eigvecs: np.ndarray
    area: float
    anisotropy: float
    asymmetry: float

    def points(self, n: int = 100, scale: float = 1.0) -> np.ndarray:
        """n x 2 points of the ellipse (restoring force per unit displacement, times ``scale``)."""
        t = np.linspace(0, 2 * np.pi, n)
        c = np.column_stack([self.major * np.cos(t), self.minor * np.sin(t)])
        return scale * c @ self.eigvecs.T


def stiffness_ellipse(K) -> Ellipse:
    """Eigen-decomposition of a 2 x 2 stiffness matrix (N/m or N m/rad) as an :class:`Ellipse`."""
    K = np.asarray(K, float)
    if K.shape != (2, 2) or not np.all(np.isfinite(K)):
        raise ParameterError(f"stiffness ellipse needs a finite 2 x 2 matrix, got {K!r}")
    S = 0.5 * (K + K.T)
    w, V = np.linalg.eigh(S)
    minor, major = w
    v = V[:, 1]
    angle = float(np.arctan2(v[1], v[0]))
    angle = (angle + np.pi / 2) % np.pi - np.pi / 2  # an axis, not a direction
    eig = V[:, ::-1]
    asym = float(np.linalg.norm(K - K.T) / max(np.linalg.norm(K), 1e-300))
    return Ellipse(float(major), float(minor), angle, eig, float(np.pi * major * minor),
                   float(major / minor) if minor > 0 else float("inf"), asym)
