"""Exact conduction delays for a :class:`~armocp.spinal.ClosedLoopArm`: fixed-step runs with
ring buffers of past afferent rates and motoneuron outputs, in Python and as generated C, and
the model of the adaptive integrator's exact-delay runs (:func:`exact_stepper`).

The loop without its delays (:meth:`ClosedLoopArm.core`) is an ODE in s = [arm state;
interneuron pools] with the delayed signals as parameters held over each step::

    s_{k+1} = ROS2_h(s_k; u_k, r_{k - D_aff}, mn_{k - D_eff})       (h = 1 ms, the export's step)
    r_k = afferent rates at s_k,   mn_k = motoneuron outputs at (s_k, u_k, r_{k - D_aff})

with D = delay / h steps (integers: the delays are rounded to the step in the data) and
the history before t = 0 equal to the settled values at the initial state.  ROS2 is the
L-stable Rosenbrock step of :mod:`armocp.export`.  :func:`run` steps it in Python with
``collections.deque`` ring buffers; :func:`delayed_step` is the same step as one CasADi
graph whose state carries the buffers as shift registers, generated and compiled to C by
:func:`export_delayed_c`, so the C runs the delays exactly and without Python.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from .derived import Derived
from .errors import BuildError, ParameterError
from .export import CFLAGS, FP_FLAGS, STEP_S, find_compiler, ros2_step


class _Loop(Derived):
    """The delay-free loop as an ODE object that :func:`armocp.export.ros2_step` takes
    (``dae``, ``nx``, ``config``), plus its signal functions."""

    def __init__(self, closed):
        if closed.is_open:
            raise ParameterError("the open arm has no delays: use armocp.export_c / simulate directly")
        self.closed, nm = closed, len(closed.muscles)
        self.aff = [sig for sig in closed.delayed_signals() if sig[0] != "efferent"]
        na, npool = closed.open_arm.nx, len(closed.pools()) * nm
        s, u = ca.SX.sym("s", na + npool), ca.SX.sym("u", closed.nu)
        r_del, a_del = ca.SX.sym("r_del", len(self.aff)), ca.SX.sym("a_del", nm)
        torque = closed.torque_inputs(u)
        c = closed.core(s[:na], s[na:], u[:nm], u[nm:2 * nm], u[2 * nm:3 * nm], torque,
                        {sig: r_del[i] for i, sig in enumerate(self.aff)}, [a_del[i] for i in range(nm)],
                        gains=closed.gain_inputs(u))
        ode = ca.vertcat(c["xdot_arm"], *c["pools_dot"])
        p = ca.vertcat(u, r_del, a_del)
        self.dae, self.nx, self.config = {"x": s, "p": p, "ode": ode}, na + npool, closed.config + "_delayed"
        self.ns, self.nu, self.nr, self.nm = na + npool, closed.nu, len(self.aff), nm
        self.y_names = list(c["y"])
        now = ca.vertcat(*[c["now"][sig] for sig in self.aff]) if self.aff else ca.SX(0, 1)
        self.signals = ca.Function("signals", [s, p], [now, ca.vertcat(*c["mn"]), ca.vertcat(*c["y"].values())],
                                   ["s", "p"], ["r_now", "mn", "y"], {"cse": True})
        step = closed.data["conduction"]["step_s"]
        self.D_aff = [int(round(closed.delays[a][m] / step)) for a, m in self.aff]
        self.D_eff = [int(round(closed.delays["efferent"][m] / step)) for m in closed.muscles]


def _loop(closed) -> _Loop:
    """The delay-free loop of ``closed``, built once per arm object (kept with it)."""
    return closed.derived("delay-free loop", lambda: _Loop(closed))


def exact_stepper(closed):
    """The compiled adaptive integrator (:class:`armocp.rosenbrock.Stepper`, RODAS4 in generated
    C) of ``closed`` with its delays exact: the states are the arm's and the pools' (no delay
    lines), the inputs ``closed.u_names`` followed by the delayed afferent rates and motoneuron
    outputs, which the driver reads from the run's own history (the method of steps), with
    each signal's conduction delay.  Outputs: ``closed.y_names``.  Built once per arm object."""
    from .rosenbrock import Stepper

    loop = _loop(closed)

    def build():
        s, p = loop.dae["x"], loop.dae["p"]
        r_now, mn, y = loop.signals(s, p)
        delays = [closed.delays[a][m] for a, m in loop.aff] + [closed.delays["efferent"][m] for m in closed.muscles]
        return Stepper(f"armocp_{loop.config}", s, p, loop.dae["ode"], outputs=y,
                       delayed=(ca.vertcat(r_now, mn), delays))

    return closed.derived(("rosenbrock", "exact delays"), build)


def exact_states(closed) -> list[str]:
    """The states of an exact-delay run: the arm's and the pools' (``closed.x_names`` without
    the delay lines)."""
    return list(closed.x_names[:_loop(closed).ns])


def initial_history(closed, x0, u0) -> np.ndarray:
    """The delayed signals before t = 0 of an exact-delay run from ``x0`` (a closed-loop state)
    with inputs ``u0``: the settled afferent rates and motoneuron outputs at x0's arm and pool
    part, in :func:`exact_stepper`'s order."""
    loop = _loop(closed)
    r0, mn0 = _initial_signals(loop, np.asarray(x0, float)[:loop.ns], np.asarray(u0, float))
    return np.r_[r0, mn0]


def tolerance_scale(closed) -> np.ndarray:
    """Per state of an exact-delay run, the factor of the absolute tolerance: a rate in pulses/s
    (the interneuron pools) is measured against ``[tolerance] rate_scale_pps`` of spinal.toml,
    as the arm's states of order one are against 1; every other state 1."""
    def build():
        scale = closed.data["tolerance"]["rate_scale_pps"]
        return np.array([scale if closed.unit(n) == "pulses/s" else 1.0 for n in exact_states(closed)])

    return closed.derived(("rosenbrock", "tolerance scale"), build).copy()


def _check_h(closed, h):
    step = closed.data["conduction"]["step_s"]
    if abs(h - step) > 1e-15:
        raise ParameterError(f"fixed step h = {h!r} s; the delays are whole multiples of {step} s, use h = {step}")


def run(closed, t_end: float, u, x0, *, h: float = STEP_S) -> dict:
    """Fixed-step run with exact delays: ``t`` (s), ``s`` (arm + pool states after each
    step, row 0 = initial), ``y`` (outputs at each t, names ``y_names``).

    ``u``: a vector in ``closed.u_names`` order or a function t -> vector (held over each
    step); ``x0``: a closed-loop state (e.g. ``closed.steady_state``) whose arm and pool part
    starts the run and whose settled signals fill the histories."""
    _check_h(closed, h)
    loop = _loop(closed)
    n = int(round(t_end / h))
    if n < 1:
        raise ParameterError(f"t_end = {t_end!r} s; expected at least one step of {h} s")
    uf = u if callable(u) else (lambda t, _u=np.asarray(u, float): _u)
    step = ros2_step(loop, h)
    s = np.asarray(x0, float)[:loop.ns].copy()
    u0 = np.asarray(uf(0.0), float)
    r0, mn0 = _initial_signals(loop, s, u0)
    r_buf = [collections.deque([r0[i]] * D, maxlen=D) for i, D in enumerate(loop.D_aff)]
    a_buf = [collections.deque([mn0[i]] * D, maxlen=D) for i, D in enumerate(loop.D_eff)]
    S, Y = [s], []
    t = np.arange(n + 1) * h
    for k in range(n + 1):
        uk = np.asarray(uf(t[k]), float)
        r_del = np.array([b[0] for b in r_buf])
        a_del = np.array([b[0] for b in a_buf])
        p = np.concatenate([uk, r_del, a_del])
        r_now, mn, y = (np.asarray(v).ravel() for v in loop.signals(s, p))
        Y.append(y)
        if k == n:
            break
        for b, v in zip(r_buf, r_now):
            b.append(v)  # the deque drops the oldest: a ring buffer of D past values
        for b, v in zip(a_buf, mn):
            b.append(v)
        s = np.asarray(step(s, p)).ravel()
        S.append(s)
    return {"t": t, "s": np.array(S), "y": np.array(Y), "y_names": loop.y_names}


def _initial_signals(loop, s, u):
    """Settled afferent rates and motoneuron outputs at s: the history before t = 0."""
    # a settled state: delayed values equal current ones; mn depends on them (fixed point)
    r = np.asarray(loop.signals(s, np.concatenate([u, np.zeros(loop.nr), np.zeros(loop.nm)]))[0]).ravel()
    mn = np.zeros(loop.nm)
    for _ in range(100):
        mn_new = np.asarray(loop.signals(s, np.concatenate([u, r, mn]))[1]).ravel()
        if np.max(np.abs(mn_new - mn)) < 1e-15:
            break
        mn = mn_new
    return r, mn_new


def delayed_step(closed, h: float = STEP_S) -> tuple[ca.Function, dict]:
    """One exact-delay step ``(z, u) -> z_next`` as one SX Function, z = [s; shift registers
    of the afferent histories; of the motoneuron histories] (oldest first), and the layout
    ``{"ns", "registers": [(signal, D), ...]}``."""
    _check_h(closed, h)
    loop = _loop(closed)
    regs = [(sig, D) for sig, D in zip(loop.aff, loop.D_aff)] + \
           [(("efferent", m), D) for m, D in zip(closed.muscles, loop.D_eff)]
    nz = loop.ns + sum(D for _, D in regs)
    z, u = ca.SX.sym("z", nz), ca.SX.sym("u", loop.nu)
    s = z[:loop.ns]
    starts, pos = [], loop.ns
    for _, D in regs:
        starts.append(pos)
        pos += D
    oldest = [z[st] for st in starts]
    r_del, a_del = ca.vertcat(*oldest[:loop.nr]) if loop.nr else ca.SX(0, 1), ca.vertcat(*oldest[loop.nr:])
    p = ca.vertcat(u, r_del, a_del)
    r_now, mn, _ = loop.signals(s, p)
    s_next = ros2_step(loop, h)(s, p)
    new = [r_now[i] for i in range(loop.nr)] + [mn[i] for i in range(loop.nm)]
    shifted = [ca.vertcat(z[st + 1:st + D], v) for st, (_, D), v in zip(starts, regs, new)]
    name = f"armocp_{loop.config}_delayed_step"
    fn = ca.Function(name, [z, u], [ca.vertcat(s_next, *shifted)], ["z", "u"], ["z_next"], {"cse": True})
    return fn, {"ns": loop.ns, "nz": nz, "registers": regs, "y_names": loop.y_names}


def initial_registers(closed, x0, u0) -> np.ndarray:
    """The exact-delay state z at the start: x0's arm and pool part and histories filled with
    the settled signals at x0 (as :func:`run` starts)."""
    loop = _loop(closed)
    s = np.asarray(x0, float)[:loop.ns]
    r0, mn0 = _initial_signals(loop, s, np.asarray(u0, float))
    regs = [np.full(D, v) for v, D in zip(np.r_[r0, mn0], loop.D_aff + loop.D_eff)]
    return np.concatenate([s, *regs])


def export_delayed_c(closed, out_dir, n_steps: int = 1000, h: float = STEP_S, opt: str = CFLAGS[0]) -> Path:
    """Generate C for the exact-delay step and an ``n_steps`` loop of it (``..._delayed_steps``:
    (z0, U) -> Z, U one column per step or one for all), compile it into a shared library
    (``cc -O2 -ffp-contract=off -fPIC -shared``; ``opt`` replaces -O2) and return its path; a
    JSON manifest names the functions, the state layout and the delays in steps."""
    fn, layout = delayed_step(closed, h)
    steps = fn.mapaccum(fn.name() + "s", n_steps, ["z"], ["z_next"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = fn.name()
    cg = ca.CodeGenerator(stem + ".c", {"with_header": True})
    cg.add(fn)
    cg.add(steps)
    cg.generate(str(out) + os.sep)
    lib = out / f"lib{stem}.so"
    cmd = [find_compiler(), opt, *FP_FLAGS, CFLAGS[1], CFLAGS[2], str(out / (stem + ".c")), "-o", str(lib), "-lm"]
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        raise BuildError(f"C compilation failed (exit {proc.returncode}): {' '.join(cmd)}\n{proc.stdout[-2000:]}")
    manifest = {"functions": {"step": fn.name(), "steps": steps.name()}, "library": lib.name, "step_s": h,
                "n_steps": n_steps, "ns": layout["ns"], "nz": layout["nz"],
                "registers": [[f"{m}.{a}", D] for (a, m), D in layout["registers"]],
                "u_names": list(closed.u_names), "casadi_version": ca.__version__}
    (out / (stem + ".json")).write_text(json.dumps(manifest, indent=1))
    return lib


def load_delayed(lib) -> dict:
    """The exported exact-delay functions (``step``, ``steps``) as ``casadi.external``."""
    lib = Path(lib)
    manifest = json.loads(lib.with_name(lib.name[3:-3] + ".json").read_text())
    return {k: ca.external(name, str(lib)) for k, name in manifest["functions"].items()}
