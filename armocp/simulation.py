"""Forward simulation: one driver for the arm, a muscle alone and a spindle alone.

The ODE arm by default with the adaptive Rosenbrock integrator in generated C
(:mod:`armocp.rosenbrock`); CasADi's SUNDIALS integrators otherwise: CVODES (BDF, variable
order and step, exact Jacobians from the graph) for an ODE, IDAS for the massless-fascicle DAE.  :func:`run_pieces` integrates a sequence of pieces, each with
its own constant parameters and output times, restarting the integrator at every piece (the
CVODES manual's advice at a discontinuity of the inputs) and keeping what was done when a
piece fails.  :func:`simulate` (the arm) holds the inputs constant over each output interval
(zero-order hold on the output grid: the input sampled at t_i acts on [t_i, t_i+1));
:meth:`armocp.muscle.Muscle.simulate` and :meth:`armocp.spindle.Spindle.ramp_and_hold` are
pieces of the same driver.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from . import checks, interrupts
from .errors import Interrupted, ParameterError, SolverError, UnknownNameError
from .io import atomic_path, write_text_atomic


@dataclass
class SimResult:
    """A simulation: samples on the output grid, by name.

    ``t`` (s, shape N), ``x`` (N x nx), ``u`` (N x nu; the input held from t[i] to t[i+1]),
    ``y`` (N x ny).  ``result["elbow.q"]`` gives a signal by name (outputs, states or inputs);
    ``status`` is ``"ok"``, ``"failed"`` or ``"interrupted"`` (then ``message`` says why and
    the samples up to there are kept).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x_names: list
    u_names: list
    y_names: list
    units: dict
    settings: dict
    stats: dict = field(default_factory=dict)
    status: str = "ok"
    message: str = ""

    def __getitem__(self, name: str) -> np.ndarray:
        for names, data in ((self.y_names, self.y), (self.x_names, self.x), (self.u_names, self.u)):
            if name in names:
                return data[:, names.index(name)]
        raise UnknownNameError(f"no signal {name!r}; outputs are e.g. {self.y_names[:8]} ...")

    @property
    def names(self) -> list:
        return ["t", *self.y_names, *self.u_names]

    def table(self) -> dict:
        """Columns by name: time, every output and every input."""
        cols = {"t": self.t}
        cols.update({n: self.y[:, i] for i, n in enumerate(self.y_names)})
        cols.update({n: self.u[:, i] for i, n in enumerate(self.u_names)})
        return cols

    def save(self, out_dir, stem: str = "simulation") -> list[Path]:
        """Write ``<stem>.csv`` (one column per signal), ``<stem>.json`` (units, settings,
        integrator statistics, status), ``<stem>.npz`` (everything, states included) and
        OpenSim's ``motion.mot`` and ``states.sto`` (:func:`armocp.osim.write_result_files`),
        each atomically."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        cols = self.table()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        csv = out / f"{stem}.csv"
        with atomic_path(csv) as tmp:
            np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        meta = {
            "columns": names, "units": {n: self.units.get(n, "1") for n in names},
            "settings": self.settings, "stats": self.stats, "status": self.status, "message": self.message,
        }
        js = write_text_atomic(out / f"{stem}.json", json.dumps(meta, indent=2, default=float))
        npz = out / f"{stem}.npz"
        with atomic_path(npz) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, t=self.t, x=self.x, u=self.u, y=self.y, x_names=self.x_names,
                         u_names=self.u_names, y_names=self.y_names, meta=json.dumps(meta, default=float))
        from .osim import write_result_files  # OpenSim motion.mot and states.sto beside the CSV

        return [csv, js, npz, *write_result_files(self, out, stem)]


def _input_function(arm, u):
    """Normalise the input forms to a function t (s) -> u vector."""
    if u is None:
        const = arm.inputs()
        return lambda t: const
    if callable(u):
        def from_callable(t):
            val = u(t)
            val = arm.inputs(**val) if isinstance(val, dict) else np.asarray(val, float)
            return _check_vector(arm, val, f"u({t:g})")
        return from_callable
    if isinstance(u, dict):
        const = arm.inputs(**u)
        return lambda t: const
    if isinstance(u, (list, tuple)) and u and isinstance(u[0], tuple):  # [(t_start, u), ...]
        starts = np.array([float(s) for s, _ in u])
        if starts[0] > 0 or np.any(np.diff(starts) <= 0):
            raise ParameterError(f"piecewise-constant inputs need increasing start times from 0 s, got {starts}")
        values = [arm.inputs(**v) if isinstance(v, dict) else _check_vector(arm, v, f"u at {s} s") for s, v in u]
        return lambda t: values[int(np.searchsorted(starts, t, side="right")) - 1]
    const = _check_vector(arm, u, "u")
    return lambda t: const


def _check_vector(arm, value, what):
    v = np.asarray(value, float).ravel()
    if v.shape != (arm.nu,):
        raise ParameterError(f"{what} has {v.size} values; expected {arm.nu} in the order of arm.u_names")
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{what} contains NaN or inf")
    if hasattr(arm, "check_inputs"):  # a model with its own input ranges (armocp.spinal.ClosedLoopArm)
        return arm.check_inputs(v, what)
    bad = [(n, x) for n, x in zip(arm.u_names, v) if (n.startswith("alpha") or arm.gamma_form == "song") and not 0 <= x <= 1]
    if bad:
        raise ParameterError(f"inputs out of range: {bad[:5]}; expected values in [0, 1]")
    return v


#: the integrators a method can name; "rosenbrock" is :mod:`armocp.rosenbrock`
INTEGRATORS = {"rosenbrock": "generated C, armocp.rosenbrock", "cvodes": "CVODES (SUNDIALS, BDF) via CasADi",
               "idas": "IDAS (SUNDIALS, BDF, DAE) via CasADi"}
#: the most integrators kept per arm and options (one per distinct output grid)
MAX_CACHED_INTEGRATORS = 64


@dataclass
class Piece:
    """One stretch of a piecewise integration: start time ``t0`` (s), output times ``grid``
    (s, increasing; may start at ``t0``) and the constant parameter vector ``p`` on it."""

    t0: float
    grid: np.ndarray
    p: np.ndarray


@dataclass
class PiecewiseRun:
    """What :func:`run_pieces` did: the states (and DAE algebraic variables) at each piece's
    output times after ``t0``, the integrator statistics, how many pieces finished, and the
    integrator's message if a piece failed (``failure``; then the later pieces are missing), or
    ``interrupted`` when a stop was requested (:mod:`armocp.interrupts`) before the last piece."""

    x: list
    z: list
    stats: dict
    done: int
    failure: str = ""
    interrupted: bool = False


def sundials(dae, t0, grid, *, method="cvodes", rtol=1e-6, atol=1e-6, max_steps=100000, linear_solver=None,
             name="sim"):
    """One CasADi SUNDIALS integrator (``"cvodes"`` for an ODE, ``"idas"`` for a DAE) of ``dae``
    (a dict or a Function) from ``t0`` to the output times ``grid`` (s)."""
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_steps}
    if linear_solver is not None:
        opts["linear_solver"] = linear_solver
    return ca.integrator(name, method, dae, float(t0), [float(t) for t in grid], opts)


def run_pieces(dae, x0, pieces, *, z0=None, input_name="p", on_piece=None, cache=None, build=None,
               **options) -> PiecewiseRun:
    """Integrate ``pieces`` one after the other from state ``x0`` (and algebraic ``z0`` for a DAE).

    Each piece starts from the last state of the one before.  Integrators are built once per
    distinct (t0, output grid) and reused.  ``options`` go to :func:`sundials`; ``input_name``
    is the integrator argument the piece's ``p`` is passed as (``"p"`` or ``"u"``);
    ``on_piece(k, t_end)`` is called after piece k (progress reports).  ``cache`` (a dict) keeps
    the integrators across calls (at most :data:`MAX_CACHED_INTEGRATORS`); ``build(t0, grid)``
    makes an integrator other than SUNDIALS' (called as ``integ(x0=..., <input_name>=...)``,
    returning ``{"xf": ...}``, with ``stats()``).  An integrator error ends the run: the result
    keeps the pieces done and says why (``failure``)."""
    cache = {} if cache is None else cache
    xs, zs = [], []
    stats = {"n_steps": 0, "n_fevals": 0}
    x, z = np.asarray(x0, float).ravel(), None if z0 is None else np.asarray(z0, float).ravel()
    for k, piece in enumerate(pieces):
        grid = np.asarray(piece.grid, float)
        key = (float(piece.t0), tuple(np.round(grid, 12)))
        if key not in cache:
            if len(cache) >= MAX_CACHED_INTEGRATORS:
                cache.pop(next(iter(cache)))
            cache[key] = build(piece.t0, grid) if build is not None else sundials(dae, piece.t0, grid, **options)
        integ = cache[key]
        args = {"x0": x, input_name: piece.p}
        if z is not None:
            args["z0"] = z
        try:
            res = integ(**args)
        except RuntimeError as exc:
            if interrupts.requested():  # a second signal cut the integrator short
                return PiecewiseRun(xs, zs, stats, k, interrupted=True)
            return PiecewiseRun(xs, zs, stats, k, str(exc).strip().splitlines()[-1])
        xf = np.asarray(res["xf"])
        drop = grid[0] == piece.t0 and xf.shape[1] == len(grid)  # the grid's first time is t0 itself
        xs.append((xf[:, 1:] if drop else xf).T)
        x = xs[-1][-1]
        if z is not None:  # IDAS returns consistent z at every output time
            zf = np.asarray(res["zf"])
            zs.append((zf[:, 1:] if drop else zf).T)
            z = zs[-1][-1]
        st = integ.stats()
        stats["n_steps"] += int(st.get("nsteps", 0))
        stats["n_fevals"] += int(st.get("nfevals", 0))
        if on_piece is not None:
            on_piece(k, float(grid[-1]))
        if interrupts.requested() and k + 1 < len(pieces):  # a safe point: the pieces done are complete
            return PiecewiseRun(xs, zs, stats, k + 1, interrupted=True)
    return PiecewiseRun(xs, zs, stats, len(pieces))


def simulate(arm, t_end: float, u=None, x0=None, *, dt: float = 0.005, t_grid=None, rtol: float = 1e-6,
             atol: float = 1e-6, method: str | None = None, chunk: float = 0.25, max_steps: int = 100000,
             progress: bool = False, compiled=False) -> SimResult:
    """Simulate ``arm`` from ``x0`` for ``t_end`` seconds.

    - ``u``: inputs, held constant over each output interval: ``None`` (all zero), a vector
      in ``arm.u_names`` order, a dict ``{"alpha": ..., "gamma_stat": ..., "gamma_dyn": ...}``
      (see :meth:`VirtualArm.inputs`), a list of ``(t_start_s, u)`` pieces, or a function of
      time t (s) returning either.
    - ``x0``: initial state (default: ``arm.steady_state`` at the middle of the joint ranges
      with the inputs at t = 0).
    - output grid: ``t_grid`` (s, increasing from 0) or every ``dt`` seconds.
    - ``method``: ``"rosenbrock"`` (default for the ODE arm where a C compiler is present:
      :mod:`armocp.rosenbrock`, RODAS4 in generated C), ``"cvodes"`` (BDF; the default without
      a compiler, with a warning, or with ``compiled``) or ``"idas"`` (the massless arm's).
      A closed spinal loop (:class:`~armocp.spinal.ClosedLoopArm` other than ``open``) on the
      Rosenbrock path runs its conduction delays exactly, read from the run's own history
      (:func:`armocp.spinal_fixed.exact_stepper`): the result's states are the arm's and the
      interneuron pools' (no delay lines), x0's delay lines are not read (the history before
      t = 0 is the settled one at x0), and the pools' absolute tolerance is scaled to their
      unit (:func:`armocp.spinal_fixed.tolerance_scale`).  CVODES integrates the loop's ODE,
      with its Padé delay lines.
    - ``rtol``, ``atol``: integrator tolerances (defaults 1e-6, 1e-6: joint angles within about
      1e-5 rad of a rtol 1e-10 run over the Fig. 7 set-up, twice as fast as atol 1e-8); ``chunk`` (s): the run is integrated in pieces
      of this length so that a failure keeps the samples before it and ``progress`` can
      report; ``max_steps``: most steps per output interval (CVODES, IDAS) or per chunk (Rosenbrock).
    - ``compiled``: ``True`` integrates the arm's compiled C code (:func:`armocp.export.compiled_ode`,
      built once and cached); or a ``casadi.Function`` ``(x, u) -> ode`` to use instead of the graph.

    Raises :class:`~armocp.errors.SolverError` if the integrator fails; its ``result``
    attribute holds the samples up to the failure.  Inside :func:`armocp.interrupts.deferred`,
    SIGINT/SIGTERM stop the run after the current chunk with :class:`~armocp.errors.Interrupted`,
    whose ``result`` holds the samples done (status ``"interrupted"``).
    """
    if not (isinstance(t_end, (int, float)) and math.isfinite(t_end) and t_end > 0):
        raise ParameterError(f"t_end = {t_end!r} s; expected a positive duration in s")
    if t_grid is None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt = {dt!r} s; expected a positive output interval in s")
        n = max(1, int(round(t_end / dt)))
        checks.output_size(n + 1, 2 * arm.nx + arm.nu + len(arm.y_names) + arm.nz, f"a simulation of {t_end:g} s every {dt:g} s")
        t_grid = np.linspace(0.0, t_end, n + 1)
    t_grid = np.asarray(t_grid, float)
    if t_grid[0] != 0 or np.any(np.diff(t_grid) <= 0):
        raise ParameterError("t_grid must start at 0 s and increase")
    if method is None and not arm.massless and compiled is False:
        from .rosenbrock import default_method

        method = default_method(arm, lambda: _rosenbrock_stepper(arm))
    method = method or ("idas" if arm.massless else "cvodes")
    if method not in INTEGRATORS:
        raise ParameterError(f"method {method!r}: expected one of {list(INTEGRATORS)}")
    if arm.massless and method != "idas":
        raise ParameterError(f"a massless arm is a DAE: use method='idas', not {method!r}")
    if method == "rosenbrock" and compiled is not False:
        raise ParameterError("compiled= selects the ODE for CVODES; the Rosenbrock integrator is compiled C already")
    ode_function = None
    if compiled is True:
        from .export import compiled_ode

        ode_function = compiled_ode(arm)
    elif compiled:
        ode_function = compiled
    if ode_function is not None and arm.massless:
        raise ParameterError("compiled simulation supports the ODE arm (massless=False) only")
    uf = _input_function(arm, u)
    U = np.array([uf(t) for t in t_grid])  # U[i] acts on [t_i, t_i+1)
    if x0 is None:
        mid = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
        nm = len(arm.muscles)
        x0 = arm.steady_state(mid, U[0][:nm], U[0][nm:2 * nm], U[0][2 * nm:])
    x0 = checks.state(arm, x0, "x0")

    settings = {"t_end": float(t_end), "n_samples": int(len(t_grid)), "method": method, "rtol": rtol,
                "atol": atol, "config": arm.config, "muscles": arm.muscles, "joints": arm.joints,
                "massless": arm.massless, "compiled": ode_function is not None or method == "rosenbrock",
                "integrator": INTEGRATORS[method], "Lce0": {m: arm.muscle[m].L0 for m in arm.muscles}}
    session, x_names = None, list(arm.x_names)
    if method == "rosenbrock":  # one compiled stepper per arm; this call's step sizes and statistics
        from . import spinal_fixed
        from .rosenbrock import Session

        closed = not getattr(arm, "is_open", True)  # a closed spinal loop: its delays exact
        scale = spinal_fixed.tolerance_scale(arm) if closed else 1.0
        session = Session(_rosenbrock_stepper(arm), rtol=rtol, atol=atol * scale, max_steps=max_steps)
        if closed:  # the delayed signals read from the run's own history, settled before t = 0
            session.start_history(spinal_fixed.initial_history(arm, x0, U[0]))
            x_names = spinal_fixed.exact_states(arm)
            settings["delays"] = "exact: read from the run's own history (method of steps), no delay lines"
        settings["integrator"] = session.describe()
    X = np.full((len(t_grid), len(x_names)), np.nan)
    X[0] = x0[:len(x_names)]
    Z = np.zeros((len(t_grid), arm.nz))  # massless: the algebraic fascicle velocities (L0/s)
    if arm.massless:
        Z[0] = _consistent_z(arm, x0, U[0])
    bounds = _pieces_of(t_grid, U, chunk)
    # U[i] is held on all of [t_i, t_j) (CasADi's control column k acts on the interval
    # that ends at output k; one constant column is the same for every k)
    pieces = [Piece(0.0, t_grid[i: j + 1] - t_grid[i], U[i]) for i, j in bounds]
    if session is not None:  # chunks with the same inputs as the next are integrated across it
        session.expect([pc.p for pc in pieces])
    if ode_function is not None:  # e.g. compiled C: a Function (x, u) -> ode
        dae = ode_function
    else:
        dae = {k: v for k, v in arm.dae.items() if k != "p"}
        dae["u"] = arm.dae["p"]

    bar = _progress_bar(t_grid[-1]) if progress else None

    def report(k, _):
        if bar is not None:
            bar.update(float(t_grid[bounds[k][1]]) - bar.n)

    start_wall = time.perf_counter()
    # csparse (sparse LU): CasADi's default QR produced NaN Newton updates on this stiff
    # system (CV_REPTD_RHSFUNC_ERR), where LU succeeded and was the fastest measured
    if session is not None:
        cache, build = {}, lambda t0, grid: session.integrator(grid)
    else:  # CasADi's integrators, kept with the arm and reused across calls (~55 ms to build each)
        build = None
        same_ode = ode_function is None or compiled is True
        key = ("integrators", method, rtol, atol, max_steps, compiled is True)
        cache = arm.derived(key, dict) if same_ode and hasattr(arm, "derived") else {}
    run = run_pieces(dae, X[0], pieces, z0=Z[0] if arm.massless else None, input_name="u", on_piece=report,
                     cache=cache, build=build, method=method, rtol=rtol, atol=atol, max_steps=max_steps,
                     linear_solver="csparse", name="arm_sim")
    for k in range(run.done):
        i, j = bounds[k]
        X[i + 1: j + 1] = run.x[k]
        if arm.massless:
            Z[i + 1: j + 1] = run.z[k]
    stats = dict(run.stats)
    status, message = "ok", ""
    i = bounds[run.done - 1][1] if run.done else 0
    if run.interrupted:  # a safe point (or a second signal cut a piece short): samples to t_i stand
        status, message = "interrupted", interrupts.message(f"at t = {t_grid[i]:.4f} s of {t_grid[-1]:.4f} s")
    elif run.failure:
        status = "failed"
        j = bounds[run.done][1]
        message = (f"integrator {method} failed between t = {t_grid[i]:.4f} s and {t_grid[j]:.4f} s "
                   f"(state at {t_grid[i]:.4f} s: " + ", ".join(
                       f"{n}={X[i, k]:.4g}" for k, n in enumerate(x_names[: 2 * arm.nq])) +
                   f"): {run.failure}")
    if bar is not None:
        bar.refresh()  # tqdm skips updates closer than its minimum interval: show where the run ended
        bar.close()
    stats["wall_time_s"] = time.perf_counter() - start_wall
    if session is not None:
        stats.update(session.stats)
    done = i + 1
    t, X, U, Z = t_grid[:done], X[:done], U[:done], Z[:done]
    if arm.massless:
        Y = np.asarray(arm.h_dae.map(done)(X.T, Z.T, U.T)).T
    else:
        Y = session.outputs(X, U) if session is not None else np.asarray(arm.h.map(done)(X.T, U.T)).T
    units = {n: arm.unit(n) for n in [*arm.y_names, *x_names]}
    units.update({n: "1" for n in arm.u_names})
    units["t"] = "s"
    result = SimResult(t, X, U, Y, x_names, list(arm.u_names), list(arm.y_names), units, settings,
                       stats, status, message)
    if status != "ok":
        err = (Interrupted if status == "interrupted" else SolverError)(message)
        err.result = result
        raise err
    return result


def _rosenbrock_stepper(arm):
    """The compiled integrator simulate runs on the Rosenbrock path: the arm's ODE, or for a
    closed spinal loop the loop with its delays exact (no delay lines)."""
    if getattr(arm, "is_open", True):
        from .rosenbrock import stepper

        return stepper(arm)
    from . import spinal_fixed

    return spinal_fixed.exact_stepper(arm)


def _pieces_of(t_grid, U, chunk):
    """(i, j) index pairs of the pieces: at most ``chunk`` seconds each (so a failure keeps the
    samples before it and progress can be reported), and a new piece wherever the input changes:
    one integrator call per run of equal inputs, restarted at every change (several input columns
    in one call also fail at tight tolerances in CasADi 3.6-3.8, casadi/casadi#3189)."""
    bounds, i = [], 0
    while i < len(t_grid) - 1:
        j = min(len(t_grid) - 1, int(np.searchsorted(t_grid, t_grid[i] + chunk - 1e-12, side="right")) - 1)
        j = max(j, i + 1)
        same = np.all(U[i + 1: j] == U[i], axis=1)
        if not same.all():
            j = i + 1 + int(np.argmin(same))
        bounds.append((i, j))
        i = j
    return bounds


def _progress_bar(t_end):
    """Simulated time against wall time, with an estimate of the time left (stderr)."""
    from tqdm import tqdm

    return tqdm(total=float(t_end), desc="simulate", unit="s", file=sys.stderr, leave=False,
                bar_format="{desc}: t = {n:.2f} / {total:.2f} s |{bar}| {elapsed} elapsed, {remaining} left")


def _consistent_z(arm, x, u):
    """Massless arm: the fascicle velocities (L0/s) that solve the force balance at (x, u)."""
    rf = ca.rootfinder("z_at_x", "newton", ca.Function("g", [arm.dae["z"], ca.vertcat(arm.dae["x"], arm.dae["p"])],
                                                         [arm.dae["alg"]]), {"abstol": 1e-12})
    return np.asarray(rf(np.zeros(arm.nz), np.r_[x, u])).ravel()


# ---------------------------------------------------------------------------------- one muscle
def simulate_muscle(muscle, t, u, lmt, x0=None, rtol: float = 1e-8, atol: float = 1e-10) -> dict:
    """Integrate a :class:`~armocp.muscle.Muscle` alone.  ``t`` time grid (s), ``u`` excitation
    on the grid, held constant on [t_i, t_{i+1}), ``lmt`` musculotendon length (m) on the grid,
    linear in between.  Mass model: CVODES (BDF); massless: IDAS on the index-1 DAE; one piece
    per interval.  ``x0`` defaults to the steady state at (u[0], lmt[0]).  Returns a dict of
    arrays on the grid: ``t``, ``x``, ``u``, ``lmt`` and the muscle's outputs ``force`` (N),
    ``activation``, ``Lce`` (m), ``Vce`` (m/s), ``F_ce`` (N), ``force_norm``, ``Lce_norm`` (L0),
    ``Vce_norm`` (L0/s).  A failing integrator raises :class:`~armocp.errors.SolverError`."""
    from .muscle_parameters import check_excitation, check_finite

    t = np.asarray(t, float)
    n = len(t)
    u = np.broadcast_to(np.asarray(u, float), (n,)).copy()
    lmt = np.broadcast_to(np.asarray(lmt, float), (n,)).copy()
    for ui in u:
        check_excitation(ui)
    check_finite("lmt", lmt, "m")
    if n < 2 or np.any(np.diff(t) <= 0):
        raise ParameterError("t must be an increasing time grid (s) with >= 2 points")
    x = np.asarray(muscle.x0(u[0], lmt[0]) if x0 is None else x0, float).ravel()
    if x.shape != (muscle.nx,):
        raise ParameterError(f"x0 has {x.size} entries; expected {muscle.nx} ({muscle.x_names})")
    z = None
    if muscle.massless:  # consistent initial Vce
        z = np.array(muscle.dynamics(x, u[0], lmt[0], 0.0)["z"]).ravel()
    rate = np.diff(lmt) / np.diff(t)
    pieces = [Piece(0.0, np.array([1.0]), np.array([u[i], lmt[i], rate[i], t[i + 1] - t[i]])) for i in range(n - 1)]
    run = run_pieces(_muscle_interval_dae(muscle), x, pieces, z0=z, method="idas" if muscle.massless else "cvodes",
                     rtol=rtol, atol=atol, max_steps=200000, name="I")
    if run.failure:
        raise SolverError(f"muscle {muscle.name}: integrator failed on [{t[run.done]:g}, {t[run.done + 1]:g}] s: "
                          f"{run.failure}")
    X = np.vstack([x] + run.x)
    Z = np.vstack([z] + run.z) if muscle.massless else None
    rate = np.append(rate, 0.0)
    outs = muscle.h_dae.map(n)(X.T, Z.T if muscle.massless else ca.DM(0, n), u, lmt, rate)
    res = {"t": t, "x": X, "u": u, "lmt": lmt}
    for k, v in zip(muscle.H_NAMES, outs):
        res[k] = np.array(v).ravel()
    return res


def _muscle_interval_dae(muscle) -> dict:
    """The muscle on one interval of length dt with Lmt linear on it, in scaled time tau in
    [0, 1]: parameters [u, Lmt at the start (m), dLmt/dt (m/s), dt (s)]."""
    x, u, dlmt = ca.SX.sym("x", muscle.nx), ca.SX.sym("u"), ca.SX.sym("rate")
    l0, dt, tau = ca.SX.sym("l0"), ca.SX.sym("dt"), ca.SX.sym("tau")
    lm = l0 + dlmt * dt * tau
    p = ca.vertcat(u, l0, dlmt, dt)
    if muscle.massless:
        z = ca.SX.sym("z", muscle.nz)
        xdot, alg = muscle.f_dae(x, z, u, lm, dlmt)
        return {"t": tau, "x": x, "z": z, "p": p, "ode": dt * xdot, "alg": alg}
    return {"t": tau, "x": x, "p": p, "ode": dt * muscle.f(x, u, lm, dlmt)}
