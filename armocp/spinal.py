"""Spinal circuits with conduction delays around the virtual arm: one closed-loop ODE.

The arm's spindles (Ia, II) and tendon organs (Ib) feed back to the alpha motoneurons
through the segmental pathways of the spinal cord, as in the "spinal-like regulator" of
Raphael, Tsianos & Loeb (2010, J Neurophysiol 104) and Tsianos, Goodner & Loeb (2014,
J Neural Eng 11:056006).  Per muscle m the motoneuron pool's excitation is::

    mn_m(t)    = sigma(descending_m(t) + sum_p s_p g_p c_p(t))             (sigma: smooth [0, 1])
    alpha_m(t) = mn_m(t - delta_eff,m)                                     (motor axon conduction)

with the pathway drives c_p (afferent rates r delayed by their conduction time
delta_aff = distance / velocity + central delay, above a smooth threshold P(r) =
softplus((r - threshold)/w) w; a threshold is an absolute rate, or, with ``threshold_from =
"rest"``, counted from each muscle's resting rate at an operating point (:func:`resting_rates`)
with the drive at rest subtracted, so that the loop is silent there and answers a stretch from
there: Feldman's tonic stretch reflex threshold):

    Ia_exc   (+)  P(Ia_m)                              monosynaptic stretch reflex
    Ia_recip (-)  sum over antagonists j of IaIN_j      tau dIaIN_j/dt = -IaIN_j + P(Ia_j)
    Ib_inh   (-)  IbIN_m                                tau dIbIN_m/dt = -IbIN_m + P(Ib_m)
    II_exc   (+)  IIIN_m                                tau dIIIN_m/dt = -IIIN_m + P(II_m)
    renshaw  (-)  RC_m                                  tau dRC_m/dt   = -RC_m + mn_m

Antagonists and synergists come from the signs of the moment arms (:func:`muscle_roles`).
Gains, thresholds, time constants, velocities and distances are in
``armocp/data/spinal.toml`` with their sources.

Delays: in the ODE (CVODES, steady states, optimal control, ``export_c``) each delayed signal
passes through a Padé approximant of exp(-s delta) (:class:`DelayLine`); exactly in
:func:`armocp.simulate`'s default (adaptive RODAS4 reading the delayed signals from the run's
own history, :func:`armocp.spinal_fixed.exact_stepper`) and, with ring buffers of past values,
in the fixed-step runs of :mod:`armocp.spinal_fixed` and its generated C.

``ClosedLoopArm(arm, "open")`` is the open-loop arm itself (the same Functions and
expressions, so results are bit-identical); other presets add states (delay lines,
interneuron pools) after the arm's, inputs ``descending.<m>``, ``gamma_stat.<m>``,
``gamma_dyn.<m>`` (and ``torque.<joint>``, N m, an external joint torque, with
``perturbation=True``), and outputs per pathway and motoneuron.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .derived import Derived
from .errors import ParameterError, SolverError, UnknownNameError
from .resources import load_data_toml
from .smooth import softplus

#: fields of a pathway entry (data file presets, ``pathways=``): gain (magnitude), threshold
#: (pps), threshold_from ("zero": an absolute rate; "rest": above each muscle's resting rate)
PATHWAY_FIELDS = ("gain", "threshold", "threshold_from")
PATHWAYS = ("Ia_exc", "Ia_recip", "Ib_inh", "II_exc", "renshaw")
#: sign of each pathway at the motoneuron and the afferent it reads (None: motoneuron output)
SIGN = {"Ia_exc": 1.0, "Ia_recip": -1.0, "Ib_inh": -1.0, "II_exc": 1.0, "renshaw": -1.0}
AFFERENT = {"Ia_exc": "Ia", "Ia_recip": "Ia", "Ib_inh": "Ib", "II_exc": "II", "renshaw": None}
VELOCITY_KEY = {"Ia": "group_I_m_per_s", "Ib": "group_I_m_per_s", "II": "group_II_m_per_s"}
POOL = {"Ia_recip": "IaIN", "Ib_inh": "IbIN", "II_exc": "IIIN", "renshaw": "RC"}
TAU_KEY = {"IaIN": "tau_Ia_s", "IbIN": "tau_Ib_s", "IIIN": "tau_II_s", "RC": "tau_renshaw_s"}
#: default order of the Padé delay approximant: the lowest whose stretch-reflex peak error
#: has reached the plateau of higher orders against the 1 ms fixed-step exact run (9.3e-6,
#: 0.02 %: that run's own error; onset within 0.74 ms, 0.65 ms of which is its sampling);
#: against the adaptive integrator's exact delays at rtol 1e-10 the peak is within 2.3e-8 and
#: the onset within 0.1 ms (order 3: 1.9e-6 and 0.3 ms); measured by
#: ``benchmarks/bench_spinal.py --part delays``
PADE_ORDER = 4


def parameters() -> dict:
    """The spinal data file ``armocp/data/spinal.toml`` as a dict."""
    return load_data_toml("spinal.toml")


def presets() -> list[str]:
    """Names of the presets in the data file (``open``, ``stretch_reflex``, ``full``, ...)."""
    return list(parameters()["presets"])


def sigma(z, k):
    """Smooth saturation of z to [0, 1] with sharpness k: softplus(k z)/k - softplus(k (z - 1))/k."""
    return (softplus(k * z) - softplus(k * (z - 1.0))) / k


def muscle_roles(arm, q=None, threshold=None) -> dict:
    """``{"antagonists": {m: [...]}, "synergists": {m: [...]}}`` from the signs of the moment
    arms (m) at joint angles q (rad; default the middle of the joint ranges): a pair acting on
    a shared joint in opposite directions and on none in the same are antagonists, the reverse
    synergists."""
    if threshold is None:
        threshold = parameters()["roles"]["moment_arm_threshold_m"]
    if q is None:
        q = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    R = arm.moment_arms(q)
    act = np.where(np.abs(R) > threshold, np.sign(R), 0.0)
    ant, syn = {m: [] for m in arm.muscles}, {m: [] for m in arm.muscles}
    for i, m in enumerate(arm.muscles):
        for j, n in enumerate(arm.muscles):
            if i == j:
                continue
            prod = act[i] * act[j]
            if np.any(prod < 0) and not np.any(prod > 0):
                ant[m].append(n)
            elif np.any(prod > 0) and not np.any(prod < 0):
                syn[m].append(n)
    return {"antagonists": ant, "synergists": syn}


#: range of the descending drives: beyond it the saturation sigma is flat (the pool silent or
#: saturated); a drive below 0 holds a muscle whose spinal feedback alone excites it more than
#: its excitation
DESCENDING_BOUNDS = (-0.5, 1.5)
#: range of each kind of closed-loop input (the first part of its name)
INPUT_BOUNDS = {"descending": DESCENDING_BOUNDS, "gamma_stat": (0.0, 1.0), "gamma_dyn": (0.0, 1.0),
                "torque": (-math.inf, math.inf), "gain": (0.0, math.inf)}


def _muscle_values(muscles, what, value) -> np.ndarray:
    """One finite value per muscle from a scalar, a sequence or a {muscle: value} dict
    (missing muscles 0)."""
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(muscles))
        if unknown:
            raise UnknownNameError(f"{what}: unknown muscle(s) {unknown}; this arm's muscles are {muscles}")
        arr = np.array([float(value.get(m, 0.0)) for m in muscles])
    else:
        arr = np.asarray(value, float)
        arr = np.full(len(muscles), float(arr)) if arr.ndim == 0 else arr
        if arr.shape != (len(muscles),):
            raise ParameterError(f"{what} has {arr.size} values; expected {len(muscles)} (one per muscle {muscles}) "
                                 "or a scalar or a {muscle: value} dict")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{what} {arr}: expected finite values")
    return arr


def resting_rates(arm, q, excitation=0.0, gamma_stat=0.0, gamma_dyn=0.0) -> dict:
    """Afferent rates (pps) of the open arm settled at q (rad) with the muscle excitations
    ``excitation`` and the fusimotor drives: ``{"Ia": {m: ...}, "II": ..., "Ib": ...}``.  A
    closed loop held at q with the same excitations (:meth:`SettledLoop.descending_for`) has
    the same arm state and hence these rates: the operating point from which thresholds with
    ``threshold_from = "rest"`` count (Feldman's tonic stretch reflex threshold, set by the
    posture held)."""
    arm = getattr(arm, "open_arm", arm)
    x = arm.steady_state(np.asarray(q, float), excitation, gamma_stat, gamma_dyn)
    y = dict(zip(arm.y_names, np.asarray(arm.h(x, arm.inputs(excitation, gamma_stat, gamma_dyn))).ravel()))
    return {a: {m: float(y[f"{m}.{a}"]) for m in arm.muscles} for a in ("Ia", "II", "Ib")}


def loop_delays(muscles, data=None) -> dict:
    """Conduction delays (s) of each muscle's loop, rounded to the fixed step of the data
    file: ``{"Ia": {m: ...}, "II": ..., "Ib": ..., "efferent": ...}``; afferent = distance /
    velocity + central delay, efferent = distance / motor velocity."""
    data = parameters() if data is None else data
    c, dist = data["conduction"], data["distance_m"]
    step = c["step_s"]
    missing = [m for m in muscles if m not in dist]
    if missing:
        raise ParameterError(f"no conduction distance for {missing} in spinal.toml [distance_m]")
    out = {"efferent": {m: round(round(dist[m] / c["alpha_motor_m_per_s"] / step) * step, 9) for m in muscles}}
    for aff, key in VELOCITY_KEY.items():
        out[aff] = {m: round(round((dist[m] / c[key] + c["central_s"]) / step) * step, 9) for m in muscles}
    return out


class DelayLine:
    """A delay of ``delay`` s as a strictly proper Padé approximant P(s d)/Q(s d) of order
    (n - 1, n) in controllable canonical form, in the scaled time s d (at rest its first state
    is the signal / a0, a0 = Q(0) / q_n: 840 for order 4, and the others are zero).

    Strictly proper (no feed-through): the approximated signal starts from zero change, as
    a delayed one does; a full (n, n) Padé would pass (-1)^n of a step at once.  The order
    is chosen from the measured error against the exact delay on the stretch-reflex response
    (``benchmarks/bench_spinal.py``; numbers in the README's closed-loop section)."""

    def __init__(self, delay: float, order: int = PADE_ORDER):
        if not (delay >= 0 and math.isfinite(delay)):
            raise ParameterError(f"delay {delay!r} s; expected a finite delay >= 0 s")
        if not (isinstance(order, int) and 1 <= order <= 10):
            raise ParameterError(f"delay approximant order {order!r}; expected an integer 1..10")
        self.delay, self.n = float(delay), (order if delay > 0 else 0)
        if self.n == 0:
            return
        n, m = self.n, self.n - 1
        # e^{-x} ~ P(x)/Q(x), x = s d (Padé coefficients, lowest power first)
        p = [math.factorial(m + n - k) * math.factorial(m) / (math.factorial(m + n) * math.factorial(k)
             * math.factorial(m - k)) * (-1) ** k for k in range(m + 1)]
        qc = [math.factorial(m + n - k) * math.factorial(n) / (math.factorial(m + n) * math.factorial(k)
              * math.factorial(n - k)) for k in range(n + 1)]
        a = np.array(qc[:n]) / qc[n]
        b = np.array(p + [0.0] * (n - len(p))) / qc[n]
        A = np.zeros((n, n))
        A[:-1, 1:] = np.eye(n - 1)
        A[-1, :] = -a
        B = np.zeros(n)
        B[-1] = 1.0
        # time scaling x = s d: dz/dt = A z / d + B u / d; output C z; DC gain C (-A^-1 B) = b0/a0 = 1
        self.A, self.B, self.C = A / self.delay, B / self.delay, b
        self.ss_state = -np.linalg.solve(A, B)  # state per unit constant input

    def derivative(self, z, u):
        return ca.mtimes(ca.DM(self.A), z) + ca.DM(self.B) * u

    def output(self, z):
        return ca.dot(ca.DM(self.C), z)


class SettledLoop(Derived):
    """Settled states of a :class:`ClosedLoopArm` (its base): the fixed point of the loop at a
    posture for given drives, and the drives for a given settled excitation."""

    def steady_state(self, q, descending=0.0, gamma_stat=0.0, gamma_dyn=0.0, *, alpha=None,
                     tol: float = 1e-12, max_iter: int = 200) -> np.ndarray:
        """State at rest at q (rad) with muscles, spindles, pools and delay lines settled for
        constant inputs: the fixed point alpha = sigma(descending + feedback(alpha)) of the
        muscles' excitations (the arm's settled state for each iterate).
        Raises :class:`~armocp.errors.SolverError` when the loop has no settled state there
        (a loop gain that runs the excitations away)."""
        if alpha is not None:
            descending = alpha
        arm = self.open_arm
        if self.is_open:
            return arm.steady_state(q, descending, gamma_stat, gamma_dyn)
        u = self.inputs(descending, gamma_stat, gamma_dyn)
        nm = len(self.muscles)
        gs, gd = u[nm:2 * nm], u[2 * nm:3 * nm]

        def settled(a):
            x_arm = arm.steady_state(q, np.clip(a, 0.0, 1.0), gs, gd)
            return x_arm, self._settled_rest(x_arm, np.clip(a, 0.0, 1.0), u)

        # fixed-point iteration a <- mn(a), damped when it does not contract: the arm's settled
        # state is itself a numeric solve, too noisy for finite-difference Newton
        a = np.array([float(sigma(v, self.data["motoneuron"]["sharpness"])) for v in u[:nm]])
        omega, last = 1.0, np.inf
        for _ in range(max_iter):
            res = settled(a)[1]["mn"] - a
            err = float(np.max(np.abs(res)))
            if err < tol:
                break
            if err > 0.9 * last:
                omega = max(0.1, 0.5 * omega)
            last = err
            a = a + omega * res
        else:
            raise SolverError(f"closed loop ({self.preset}) has no settled state at q = {np.degrees(q).round(2)} deg "
                              f"for these drives: the excitations did not settle in {max_iter} iterations "
                              f"(residual {err:.2e}); either the spinal gains run the loop away (see "
                              "armocp.spinal.stability) or, with Virtual Muscle's exact switches, the "
                              "fixed point falls into a step of the discrete recruitment: an arm built "
                              "with smooth= (e.g. VirtualArm('va6', smooth=20)) has a continuous one")
        x_arm, rest = settled(a)
        return np.concatenate([x_arm, rest["x"]])

    def descending_for(self, q, alpha, gamma_stat=0.0, gamma_dyn=0.0):
        """Descending drives with which the closed loop settles at q (rad) with the muscle
        excitations ``alpha`` (e.g. an open-loop posture solution of :func:`armocp.solve_posture`):
        sigma^-1(alpha) minus the spinal feedback at that settled state.  Returns (descending,
        x): the same arm state as the open arm's, plus the pools and delay lines.  The
        open-loop static problems thus carry over to the closed loop unchanged."""
        arm, nm = self.open_arm, len(self.muscles)
        a = arm.inputs(alpha, gamma_stat, gamma_dyn)[:nm]
        if self.is_open:
            return a, arm.steady_state(q, a, gamma_stat, gamma_dyn)
        k = self.data["motoneuron"]["sharpness"]
        if np.any(a <= float(sigma(-0.5, k))) or np.any(a >= float(sigma(1.5, k))):
            raise ParameterError(f"alpha {a.round(4)}: expected excitations strictly inside the motoneuron "
                                 f"saturation's range ({float(sigma(-0.5, k)):.1e}, {float(sigma(1.5, k)):.4f})")
        x_arm = arm.steady_state(q, a, gamma_stat, gamma_dyn)
        u0 = self.inputs(0.0, gamma_stat, gamma_dyn)
        y = dict(zip(arm.y_names, np.asarray(arm.h(x_arm, np.r_[a, u0[nm:3 * nm]])).ravel()))
        delayed = {(f, m): ca.DM(y[f"{m}.{f}"]) for f in self.used_afferents() for m in self.muscles}
        npool = len(self.pools()) * nm
        torque = self.torque_inputs(ca.DM(u0))

        def core(p):
            return self.core(ca.DM(x_arm), ca.DM(p), u0[:nm], u0[nm:2 * nm], u0[2 * nm:3 * nm], torque, delayed,
                             [ca.DM(v) for v in a], gains=self.gain_inputs(ca.DM(u0)))

        p0 = np.zeros(npool)
        pools_dot = np.asarray(ca.vertcat(*core(p0)["pools_dot"])).ravel() if npool else p0
        p = np.zeros(npool)
        for i, name in enumerate(self.pools()):
            tau = self.data["interneurons"][TAU_KEY[name]]
            p[i * nm:(i + 1) * nm] = a if name == "RC" else tau * pools_dot[i * nm:(i + 1) * nm]
        c = core(p)
        feedback = np.array([float(c["y"][f"{m}.spinal.excitation"]) for m in self.muscles])  # with d = 0
        z = np.empty(nm)
        for i, target in enumerate(a):  # sigma is increasing: bisection
            lo, hi = -0.5, 1.5
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if float(sigma(mid, k)) < target else (lo, mid)
            z[i] = 0.5 * (lo + hi)
        descending = z - feedback
        rest = self._settled_rest(x_arm, a, np.r_[descending, u0[nm:]])
        return descending, np.concatenate([x_arm, rest["x"]])

    def _settled_rest(self, x_arm, alpha, u) -> dict:
        """Pools and delay lines settled on the arm state x_arm with muscle excitations alpha."""
        nm = len(self.muscles)
        y = dict(zip(self.open_arm.y_names, np.asarray(self.open_arm.h(x_arm, np.r_[alpha, u[nm:3 * nm]])).ravel()))
        now = {(a, m): y[f"{m}.{a}"] for a in ("Ia", "II", "Ib") for m in self.muscles}
        pools = self.pools()
        # pools at rest: their targets; RC target = mn, solved with mn (RC depends on mn: fixed point)
        x_sym = ca.SX.sym("p", len(pools) * nm)
        delayed = {k: ca.DM(v) for k, v in now.items() if k[0] in self.used_afferents()}
        c = self.core(ca.DM(x_arm), x_sym, u[:nm], u[nm:2 * nm], u[2 * nm:3 * nm], self.torque_inputs(ca.DM(u)),
                      delayed, [ca.DM(v) for v in alpha], gains=self.gain_inputs(ca.DM(u)))
        g = ca.Function("g", [x_sym], [ca.vertcat(*c["pools_dot"]), ca.vertcat(*c["mn"])])
        p = np.zeros(len(pools) * nm)
        for _ in range(50 if p.size else 0):  # pools are linear in their targets except RC via mn: Newton
            r, _mn = g(p)
            if np.max(np.abs(np.asarray(r))) < 1e-13:
                break
            J = ca.Function("J", [x_sym], [ca.jacobian(ca.vertcat(*c["pools_dot"]), x_sym)])(p)
            p = p - np.linalg.solve(np.asarray(J), np.asarray(r).ravel())
        mn = np.asarray(g(p)[1]).ravel()
        rest = [p]
        for sig, (_, line) in self.lines.items():
            val = mn[self.muscles.index(sig[1])] if sig[0] == "efferent" else now[sig]
            rest.append(line.ss_state * val)
        return {"x": np.concatenate(rest), "mn": mn}


class LoopInputs:
    """The closed loop's input vector: its parts (torques, free gains), ranges and assembly
    (the base of :class:`ClosedLoopArm`, which sets ``muscles``, ``nq``, ``u_names``, ``gains``,
    ``free_gains``, ``perturbation`` and ``open_arm``)."""

    def torque_inputs(self, u):
        """The external joint torques in an input vector (None without ``perturbation``)."""
        nm = len(self.muscles)
        return u[3 * nm:3 * nm + self.nq] if self.perturbation else None

    def gain_inputs(self, u) -> dict:
        """{pathway: the free gain's entry of the input vector u} (``free_gains``)."""
        start = 3 * len(self.muscles) + (self.nq if self.perturbation else 0)
        return {p: u[start + i] for i, p in enumerate(self.free_gains)}

    def input_bounds(self) -> dict:
        """{input name: (lower, upper)}: the range each input accepts (:data:`INPUT_BOUNDS` by
        kind: descending drives in :data:`DESCENDING_BOUNDS`, gammas in [0, 1], torques
        unbounded, free gains >= 0); the open preset's are the open arm's (alpha in [0, 1],
        gamma too with Song's activation map)."""
        if self.is_open:
            song = self.gamma_form == "song"
            return {n: (0.0, 1.0) if n.startswith("alpha") or song else (-math.inf, math.inf) for n in self.u_names}
        return {n: INPUT_BOUNDS[n.split(".", 1)[0]] for n in self.u_names}

    def check_inputs(self, u, what="u") -> np.ndarray:
        """u as a vector, each entry within :meth:`input_bounds`; a ParameterError names the
        inputs out of range and their ranges."""
        u = np.asarray(u, float).ravel()
        bad = [(n, float(v), lim) for (n, lim), v in zip(self.input_bounds().items(), u) if not lim[0] <= v <= lim[1]]
        if bad:
            raise ParameterError(f"{what} out of range: " + ", ".join(f"{n} = {v:g} (expected [{lo:g}, {hi:g}])"
                                                                      for n, v, (lo, hi) in bad[:5]))
        return u

    def inputs(self, descending=0.0, gamma_stat=0.0, gamma_dyn=0.0, torque=None, *, alpha=None,
               gains=None) -> np.ndarray:
        """The input vector: descending drives to the motoneuron pools (``alpha`` is accepted
        as its name too, so that problem files written for the open arm run; within
        :data:`DESCENDING_BOUNDS`, negative below sigma's floor), gamma drives (in [0, 1]),
        each a scalar, a sequence or a {muscle: value} dict, with ``perturbation=True``
        external joint torques (N m; {joint: value} or a sequence) and with ``free_gains`` the
        gains ({pathway: value}; default the preset's)."""
        if alpha is not None:
            descending = alpha
        if self.is_open:
            if torque is not None:
                raise ParameterError("this arm has no torque inputs; build it with perturbation=True")
            return self.open_arm.inputs(descending, gamma_stat, gamma_dyn)
        # the open arm's parsing; the descending drives are checked against their own range below
        d = _muscle_values(self.muscles, "descending", descending)
        u = np.concatenate([d, self.open_arm.inputs(0.0, gamma_stat, gamma_dyn)[len(self.muscles):]])
        if self.perturbation:
            t = np.zeros(self.nq)
            if isinstance(torque, dict):
                unknown = sorted(set(torque) - set(self.joints))
                if unknown:
                    raise UnknownNameError(f"torque: unknown joint(s) {unknown}; joints are {self.joints}")
                t = np.array([float(torque.get(j, 0.0)) for j in self.joints])
            elif torque is not None:
                t = np.broadcast_to(np.asarray(torque, float), (self.nq,)).copy()
            if not np.all(np.isfinite(t)):
                raise ParameterError(f"torque {t} N m: expected finite values")
            u = np.concatenate([u, t])
        elif torque is not None:
            raise ParameterError("this arm has no torque inputs; build it with perturbation=True")
        unknown = sorted(set(gains or {}) - set(self.free_gains))
        if unknown:
            raise UnknownNameError(f"gains {unknown}: this arm's free gains are {self.free_gains}")
        u = np.concatenate([u, [float((gains or {}).get(p, self.gains[p]["gain"])) for p in self.free_gains]])
        return self.check_inputs(u, "inputs")


class ClosedLoopArm(SettledLoop, LoopInputs):
    """The virtual arm with its spinal circuits (module doc): the public interface of
    :class:`~armocp.arm.VirtualArm` (``x_names``, ``u_names``, ``y_names``, ``f``, ``h``,
    ``dae``, ``inputs``, ``steady_state``, ``outputs``, ``unit``, ...), so that
    :func:`armocp.simulate.simulate`, the optimal-control problems and
    :func:`armocp.export.export_c` take it as they take the open arm.

    ``ClosedLoopArm(arm, preset="stretch_reflex")``; ``pathways={"Ia_exc": {"gain": ...,
    "threshold": ...}}`` overrides a preset's entries; ``gamma`` is kept as inputs;
    ``delay_order``: Padé order of the ODE's delay lines; ``perturbation=True`` adds external
    joint-torque inputs; ``roles_q`` (rad): the posture at which the muscles' roles are read.
    """

    def __init__(self, arm, preset: str = "open", *, pathways=None, delay_order: int = PADE_ORDER,
                 perturbation: bool = False, roles_q=None, rest_rates=None, free_gains=()):
        if getattr(arm, "massless", False):
            raise ParameterError("the spinal layer wraps the ODE arm (massless=False) only")
        data = parameters()
        if preset not in data["presets"]:
            raise UnknownNameError(f"unknown spinal preset {preset!r}; expected one of {list(data['presets'])}")
        gains = {k: dict(v) for k, v in data["presets"][preset].items()}
        for name, entry in (pathways or {}).items():
            if name not in PATHWAYS:
                raise UnknownNameError(f"unknown pathway {name!r}; expected one of {list(PATHWAYS)}")
            bad = sorted(set(entry) - set(PATHWAY_FIELDS))
            if bad:
                raise ParameterError(f"pathway {name!r}: unknown field(s) {bad}; expected {', '.join(PATHWAY_FIELDS)}")
            gains[name] = {"gain": 0.0, "threshold": 0.0, **gains.get(name, {}), **entry}
        for name, entry in gains.items():
            if not (math.isfinite(entry["gain"]) and entry["gain"] >= 0):
                raise ParameterError(f"pathway {name!r} gain {entry['gain']!r}; expected a magnitude >= 0 "
                                     "(the sign is the pathway's)")
        self.open_arm, self.preset, self.data = arm, preset, data
        self.gains = {k: v for k, v in gains.items() if v["gain"] > 0}
        self.thresholds, self.rest_drive = self._thresholds(arm.muscles, rest_rates)
        self.perturbation = bool(perturbation)
        self.free_gains = list(free_gains)
        unused = [p for p in self.free_gains if p not in self.gains]
        if unused:
            raise ParameterError(f"free gains {unused}: expected pathways of preset {preset!r} with a gain > 0, "
                                 f"i.e. among {sorted(self.gains)}")
        # the open arm's public description, shared
        for attr in ("muscles", "joints", "skeleton", "paths", "muscle", "spindle", "gamma_form", "nq", "locked"):
            setattr(self, attr, getattr(arm, attr))
        self.massless, self.z_names, self.nz = False, [], 0
        self.roles = muscle_roles(arm, roles_q)
        self.delays = loop_delays(self.muscles, data)
        self.delay_order = delay_order
        self.config = arm.config if self.is_open else f"{arm.config}_{preset}"
        if self.is_open:
            self.x_names, self.u_names, self.y_names = arm.x_names, arm.u_names, arm.y_names
            self.f, self.h, self.dae = arm.f, arm.h, arm.dae
        else:
            self._build()
        self.nx, self.nu = len(self.x_names), len(self.u_names)

    def _thresholds(self, muscles, rest_rates):
        """Per pathway and muscle the threshold (pps) and the pathway's drive at rest, which a
        threshold counted from the resting rate subtracts (so that the pathway is silent at
        the operating point and answers a stretch from there)."""
        w = self.data["motoneuron"]["threshold_width_pps"]
        thresholds, rest_drive = {}, {}
        for p, entry in self.gains.items():
            origin = entry.get("threshold_from", "zero")
            if origin not in ("zero", "rest"):
                raise ParameterError(f"pathway {p!r}: threshold_from = {origin!r}; expected 'zero' or 'rest'")
            if not math.isfinite(entry["threshold"]):
                raise ParameterError(f"pathway {p!r}: threshold {entry['threshold']!r} pps; expected a finite rate")
            aff = AFFERENT[p]
            if origin == "zero" or aff is None:
                thresholds[p] = {m: float(entry["threshold"]) for m in muscles}
                continue
            if rest_rates is None or aff not in rest_rates:
                raise ParameterError(f"pathway {p!r} counts its threshold from the resting {aff} rates: give "
                                     "rest_rates=armocp.spinal.resting_rates(arm, q, excitation, gamma_stat, "
                                     "gamma_dyn)")
            missing = [m for m in muscles if m not in rest_rates[aff]]
            if missing:
                raise ParameterError(f"rest_rates[{aff!r}] has no rate for {missing}")
            thresholds[p] = {m: float(rest_rates[aff][m]) + float(entry["threshold"]) for m in muscles}
            rest_drive[p] = {m: float(w * softplus(-float(entry["threshold"]) / w)) for m in muscles}
        return thresholds, rest_drive

    # ------------------------------------------------------------------ description
    @property
    def is_open(self) -> bool:
        """True when no pathway is active and no torque input is asked: the open-loop arm itself."""
        return not self.gains and not self.perturbation

    def used_afferents(self) -> list[str]:
        """Afferent kinds read by the active pathways, in the order Ia, II, Ib."""
        used = {AFFERENT[p] for p in self.gains} - {None}
        return [a for a in ("Ia", "II", "Ib") if a in used]

    def pools(self) -> list[str]:
        """Interneuron pools of the active pathways."""
        return [POOL[p] for p in PATHWAYS if p in self.gains and p in POOL]

    def loop_delay(self, muscle: str, afferent: str = "Ia") -> float:
        """Afferent + central + efferent delay (s) of muscle's monosynaptic loop from ``afferent``."""
        return self.delays[afferent][muscle] + self.delays["efferent"][muscle]

    # ------------------------------------------------------------------ graph
    def core(self, x_arm, pools, d, g_stat, g_dyn, torque, delayed, alpha, gains=None):
        """The loop without its delays, as SX: the arm at state ``x_arm`` driven by muscle
        excitations ``alpha`` (the delayed motoneuron outputs), the pools' states, and the
        delayed afferent rates ``delayed`` ({(afferent, muscle): expr}); ``gains``: {pathway:
        expr} in place of the preset's gains (the free gains' inputs).  Returns
        ``xdot_arm``, ``pools_dot`` (list), ``mn`` (motoneuron outputs, list), ``now``
        ({(afferent, muscle): current rate}), ``y`` (name -> expr)."""
        arm, nm = self.open_arm, len(self.muscles)
        u_arm = ca.vertcat(*alpha, g_stat, g_dyn)
        xdot = arm.f(x_arm, u_arm)
        y_arm = arm.h(x_arm, u_arm)
        y = {n: y_arm[i] for i, n in enumerate(arm.y_names)}
        if torque is not None:  # external joint torque: the ABA is linear in tau
            nq = self.nq
            q, v = x_arm[:nq], x_arm[nq:2 * nq]
            extra = self.skeleton.aba(q, v, torque) - self.skeleton.aba(q, v, ca.DM.zeros(nq))
            xdot = ca.vertcat(xdot[:nq], xdot[nq:2 * nq] + extra, xdot[2 * nq:])
            for j, name in enumerate(self.joints):
                y[f"{name}.qddot"] = xdot[nq + j]
                y[f"torque.{name}"] = torque[j]
        now = {(a, m): y[f"{m}.{a}"] for a in ("Ia", "II", "Ib") for m in self.muscles}
        w = self.data["motoneuron"]["threshold_width_pps"]
        k = self.data["motoneuron"]["sharpness"]

        def drive(p, m):
            r = delayed[(AFFERENT[p], m)]
            above = w * softplus((r - self.thresholds[p][m]) / w)
            return above - self.rest_drive[p][m] if p in self.rest_drive else above

        gain = {p: (gains or {}).get(p, entry["gain"]) for p, entry in self.gains.items()}
        pool_names = self.pools()
        P = {name: pools[i * nm:(i + 1) * nm] for i, name in enumerate(pool_names)}
        contrib = {p: [0.0] * nm for p in PATHWAYS}
        for i, m in enumerate(self.muscles):
            if "Ia_exc" in self.gains:
                contrib["Ia_exc"][i] = gain["Ia_exc"] * drive("Ia_exc", m)
            if "Ia_recip" in self.gains:
                idx = [self.muscles.index(n) for n in self.roles["antagonists"][m]]
                contrib["Ia_recip"][i] = -gain["Ia_recip"] * sum(P["IaIN"][j] for j in idx)
            for p in ("Ib_inh", "II_exc", "renshaw"):
                if p in self.gains:
                    contrib[p][i] = SIGN[p] * gain[p] * P[POOL[p]][i]
        excitation = [d[i] + sum(contrib[p][i] for p in PATHWAYS) for i in range(nm)]
        mn = [sigma(e, k) for e in excitation]
        pools_dot = []
        for name in pool_names:
            tau = self.data["interneurons"][TAU_KEY[name]]
            for i, m in enumerate(self.muscles):
                if name == "RC":
                    target = mn[i]
                else:
                    p = next(p for p, pool in POOL.items() if pool == name)
                    target = drive(p, m)
                pools_dot.append((target - P[name][i]) / tau)
        for i, m in enumerate(self.muscles):
            for p in PATHWAYS:
                if p in self.gains:
                    y[f"{m}.spinal.{p}"] = contrib[p][i]
            y[f"{m}.spinal.excitation"] = excitation[i]
            y[f"{m}.mn"] = mn[i]
        return {"xdot_arm": xdot, "pools_dot": pools_dot, "mn": mn, "now": now, "y": y}

    def delayed_signals(self) -> list[tuple[str, str]]:
        """The delayed signals in state order: (afferent, muscle) pairs, then ("efferent", muscle)."""
        return [(a, m) for a in self.used_afferents() for m in self.muscles] + [("efferent", m) for m in self.muscles]

    def _build(self):
        arm, nm = self.open_arm, len(self.muscles)
        x_names = list(arm.x_names)
        pools = self.pools()
        x_names += [f"{m}.{name}" for name in pools for m in self.muscles]
        lines = {}
        for sig in self.delayed_signals():
            delay = self.delays[sig[0]][sig[1]]
            line = DelayLine(delay, self.delay_order)
            lines[sig] = (len(x_names), line)
            x_names += [f"{sig[1]}.delay.{sig[0]}.{k}" for k in range(line.n)]
        self.lines, self.x_names = lines, x_names
        self.u_names = [f"{k}.{m}" for k in ("descending", "gamma_stat", "gamma_dyn") for m in self.muscles]
        if self.perturbation:
            self.u_names += [f"torque.{j}" for j in self.joints]
        self.u_names += [f"gain.{p}" for p in self.free_gains]
        x, u = ca.SX.sym("x", len(x_names)), ca.SX.sym("u", len(self.u_names))
        na, npool = arm.nx, len(pools) * nm
        torque = self.torque_inputs(u)

        def out(sig):
            start, line = lines[sig]
            return line.output(x[start:start + line.n]) if line.n else None

        delayed = {sig: out(sig) for sig in lines if sig[0] != "efferent"}
        # zero-delay lines pass the current signal: those need the arm's outputs first
        alpha = [out(("efferent", m)) for m in self.muscles]
        if any(a is None for a in alpha) or any(v is None for v in delayed.values()):
            raise ParameterError("a loop delay rounds to 0 ms; the closed loop needs delays of at least one step")
        c = self.core(x[:na], x[na:na + npool], u[:nm], u[nm:2 * nm], u[2 * nm:3 * nm], torque, delayed, alpha,
                      gains=self.gain_inputs(u))
        xdot = [c["xdot_arm"], *c["pools_dot"]]
        for sig, (start, line) in lines.items():
            src = c["mn"][self.muscles.index(sig[1])] if sig[0] == "efferent" else c["now"][sig]
            xdot.append(line.derivative(x[start:start + line.n], src))
        ode = ca.vertcat(*xdot)
        self.y_names = list(c["y"])
        y = ca.vertcat(*c["y"].values())
        self.f = ca.Function("f", [x, u], [ode], ["x", "u"], ["xdot"], {"cse": True})
        self.h = ca.Function("h", [x, u], [y], ["x", "u"], ["y"], {"cse": True})
        self.dae = {"x": x, "p": u, "ode": ode}

    # ------------------------------------------------------------------ numeric helpers
    def index(self, name: str) -> int:
        """Position of a state name in x."""
        try:
            return self.x_names.index(name)
        except ValueError:
            raise UnknownNameError(f"unknown state {name!r}; states are e.g. {self.x_names[:6]} ...") from None

    def unit(self, signal: str) -> str:
        """Unit of a signal name; the spinal signals are excitations (1) or rates (pulses/s)."""
        if ".delay." in signal:
            return "1" if ".delay.efferent." in signal else "pulses/s"
        if signal.startswith("torque."):
            return "N m"
        last = signal.rsplit(".", 1)[-1]
        if last in ("IaIN", "IbIN", "IIIN"):
            return "pulses/s"
        return self.open_arm.unit(signal)

    def lmt(self, q):
        return self.open_arm.lmt(q)

    def moment_arms(self, q):
        return self.open_arm.moment_arms(q)

    def outputs(self, x, u) -> dict:
        """Named outputs at one state."""
        return dict(zip(self.y_names, np.asarray(self.h(x, u)).ravel()))

    def __repr__(self):
        return (f"ClosedLoopArm({self.open_arm.config!r}, preset {self.preset!r}: pathways {sorted(self.gains)}, "
                f"{self.nx} states, {self.nu} inputs)")


def stability(arm, x, u, tol: float = 1e-6) -> dict:
    """Eigenvalues (1/s) of the linearised ODE at (x, u): ``eigenvalues`` (sorted by real
    part, largest first), ``max_real``, ``unstable`` (max_real > tol: a growing mode) and the
    state each unstable mode lives in most (``modes``: name of the largest eigenvector entry)."""
    J = np.asarray(ca.Function("J", [arm.dae["x"], arm.dae["p"]], [ca.jacobian(arm.dae["ode"], arm.dae["x"])])(x, u))
    w, V = np.linalg.eig(J)
    order = np.argsort(-w.real)
    w, V = w[order], V[:, order]
    modes = [arm.x_names[int(np.argmax(np.abs(V[:, k])))] for k in range(len(w)) if w[k].real > tol]
    return {"eigenvalues": w, "max_real": float(w[0].real), "unstable": bool(w[0].real > tol), "modes": modes}
