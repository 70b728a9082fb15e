"""C export of a :class:`~armocp.arm.VirtualArm`: generated code, a shared library, ``casadi.external``.

``export_c(arm, out_dir)`` writes, for configuration ``<c>`` (e.g. ``va6``)::

    armocp_<c>.c / .h             CasADi-generated C (self-contained, needs only libm) and declarations
    armocp_<c>_step.c / .h        the same for the integrator step (a file of its own: compiled concurrently)
    armocp_<c>_model.h            sizes, the names and units of states, inputs, outputs and residual rows
                                  in their order, index macros and the step size
    armocp_<c>_example.h          a settled initial state and constant inputs for the C example
    libarmocp_<c>.so              the compiled library (cc -O2 -ffp-contract=off -fPIC, -shared)
    armocp_<c>.json               manifest: function names, sizes, versions, compile commands and time

Units: SI throughout (angles rad, lengths m, forces N, time s), fascicle-internal states as in
:mod:`armocp.muscle` / :mod:`armocp.spindle`, afferents pulses/s, inputs dimensionless in [0, 1].

The exported functions (C symbol ``armocp_<c>_<name>``; every one is ``casadi.external``-loadable):

    f(x, u) -> xdot              the ODE (units of each state per s)
    h(x, u) -> y                 the named outputs (``arm.y_names``)
    dfdx(x, u) -> J_x            d xdot / d x, sparse (CasADi compressed-column form)
    dfdu(x, u) -> J_u            d xdot / d u, sparse
    equilibrium(x, u) -> r       static-equilibrium residual: xdot with every joint velocity set
                                 to zero, without the (then trivial) dq/dt rows; r = 0 exactly when
                                 the arm can stay at rest at q with its muscles and spindles settled
    step(x, u) -> x_next         one fixed step of ``STEP_S`` = 1 ms (see below), u held constant
    steps(x0, U) -> X            ``round(1 s / STEP_S)`` = 1000 such steps in a C loop; U is nu x N
                                 (column k acts on step k; nu x 1 holds it for all steps),
                                 X[:, k] the state after step k + 1
    ode(x, u) -> ode             f again, named for ``casadi.integrator``, with ``jac_..._ode`` so that
                                 CVODES gets its Jacobian from the same library

The integrator step: ROS2, the two-stage Rosenbrock method of Verwer, Spee, Blom & Hundsdorfer
(1999, SIAM J. Sci. Comput. 20:1456), gamma = 1 + 1/sqrt(2)::

    (I - gamma h J) k1 = f(x_n)
    (I - gamma h J) k2 = f(x_n + h k1) - 2 k1
    x_{n+1} = x_n + 3/2 h k1 + 1/2 h k2,       J = df/dx (x_n), exact, by AD

Why this one: the spindles' intrafusal masses give eigenvalues down to about -1e5 /s (va6,
measured), so an explicit step of 1 ms is out; ROS2 is L-stable with the exact Jacobian (the stiff modes are damped, not
ringing), second order, and linearly implicit: one Jacobian, one sparse factorisation and two
solves per step, i.e. exactly one Newton iteration per stage with no iteration count to tune
and no convergence test (a fixed-cost step for real-time use).  Against CVODES, ROS2 is far more
accurate than backward Euler, whose error is its first order and not the Newton solve
(iterating more buys nothing).  The linear systems are solved by a
symbolic sparse LU (:class:`SparseLU`, approximate-minimum-degree order, no pivoting):
written in SX, so factorisation and solves are straight-line C with no run-time decisions,
and cheaper than CasADi's symbolic sparse QR.  Measurements (accuracy of the schemes, costs):
``docs/performance.md`` and ``benchmarks/bench_export.py``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from . import __version__
from .errors import BuildError, ParameterError, UnknownNameError

#: fixed integrator step (s)
STEP_S = 1e-3
#: ROS2's gamma (L-stable choice)
ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
#: the functions export_c can generate, in the order they are written
FUNCTIONS = ("f", "h", "dfdx", "dfdu", "equilibrium", "step", "steps", "ode")
#: the example run of the standalone C program (angles: middle of the joint ranges)
EXAMPLE = {"alpha": 0.1, "gamma_stat": 0.3, "gamma_dyn": 0.3, "t_end": 1.0}
CFLAGS = ("-O2", "-fPIC", "-shared")
#: no fused multiply-add contraction (GCC contracts by default where the target has FMA, e.g.
#: aarch64): compiled code then rounds like CasADi's virtual machine, and IPOPT, whose path
#: through these non-convex problems turns on rounding, takes the same one either way
FP_FLAGS = ("-ffp-contract=off",)
INSTALL_HINT = "install one, e.g. `apt-get install gcc` (Debian/Ubuntu), or set CC to a C compiler"


# ---------------------------------------------------------------------------------- symbolic
def ros2_step(arm, h: float = STEP_S) -> ca.Function:
    """One ROS2 step of ``h`` seconds, ``(x, u) -> x_next`` (module doc), as an SX
    ``casadi.Function`` (straight-line: Jacobian, sparse LU and both stages in one graph)."""
    return _core(arm)["step"](h)


class SparseLU:
    """Symbolic sparse LU factorisation of a square SX matrix, without pivoting, in the
    approximate-minimum-degree order of its pattern (CasADi ``Sparsity.amd``).

    Work and fill follow the sparsity, so the ROS2 step's LU of I - gamma h J costs about
    1e3 operations for va6 where CasADi's symbolic sparse Householder QR costs 1.2e4.  No
    pivoting is a choice, not a guarantee: it suits I - gamma h J, whose diagonal is 1 plus
    gamma h times the (negative) self-rates of the stiff states, so the stiff rows are led by
    large pivots; ``tests/test_export.py`` checks the generated step against the same formula
    solved with LAPACK's pivoted LU at random states (agreement to 1e-10 relative).
    """

    def __init__(self, A: ca.SX):
        n = A.shape[0]
        if A.shape != (n, n):
            raise ParameterError(f"SparseLU needs a square matrix, got {A.shape}")
        sp = A.sparsity()
        perm = list((sp + sp.T).amd())
        Ap = A[perm, perm]
        colind, row = Ap.sparsity().colind(), Ap.sparsity().row()
        nz = Ap.nonzeros()
        rows = [dict() for _ in range(n)]  # row i: {column: expression}
        for j in range(n):
            for k in range(colind[j], colind[j + 1]):
                rows[row[k]][j] = nz[k]
        below = [set() for _ in range(n)]  # column k: rows i > k with an entry
        for i, r in enumerate(rows):
            for j in r:
                if i > j:
                    below[j].add(i)
        lower = [dict() for _ in range(n)]  # multipliers l_ik
        for k in range(n):
            if k not in rows[k]:
                raise ParameterError(f"SparseLU: structurally zero pivot at {k}; the matrix is singular")
            piv, urow = rows[k][k], [(j, v) for j, v in rows[k].items() if j > k]
            for i in sorted(below[k]):
                l = rows[i].pop(k) / piv
                lower[i][k] = l
                ri = rows[i]
                for j, v in urow:
                    if j in ri:
                        ri[j] = ri[j] - l * v
                    else:
                        ri[j] = -l * v
                        if i > j:
                            below[j].add(i)
        self.n, self.perm, self.lower = n, perm, lower
        self.upper = [{j: v for j, v in rows[i].items() if j > i} for i in range(n)]
        self.diag = [rows[i][i] for i in range(n)]

    def solve(self, b: ca.SX) -> ca.SX:
        """x with A x = b (b a column, SX)."""
        y = [b[p] for p in self.perm]
        for i in range(self.n):
            for k, l in self.lower[i].items():
                y[i] = y[i] - l * y[k]
        xs = [None] * self.n
        for i in reversed(range(self.n)):
            s = y[i]
            for j, v in self.upper[i].items():
                s = s - v * xs[j]
            xs[i] = s / self.diag[i]
        out = ca.SX.zeros(self.n)
        out[self.perm] = ca.vertcat(*xs)
        return out


def equilibrium_names(arm) -> list[str]:
    """Row names of the static-equilibrium residual: ``<joint>.qddot`` then ``<state>.dot``."""
    return [f"{j}.qddot" for j in arm.joints] + [f"{n}.dot" for n in arm.x_names[2 * arm.nq:]]


def _core(arm) -> dict:
    """The SX building blocks, built once per arm: ``ode`` (x, u) -> xdot; ``derivatives``
    (x, u) -> (xdot, df/dx, df/du) (one graph, common subexpressions shared); and ``step(h)``,
    the ROS2 step (x, u) -> x_next as one SX graph with its sparse LU (:class:`SparseLU`)."""
    return arm.derived("export core", lambda: _build_core(arm))


def _build_core(arm) -> dict:
    x, u, ode = arm.dae["x"], arm.dae["p"], arm.dae["ode"]
    pre, nx, opts = _prefix(arm), arm.nx, {"cse": True}
    Jx, Ju = ca.jacobian(ode, x), ca.jacobian(ode, u)
    core = {
        "ode": ca.Function(pre + "ode", [x, u], [ode], ["x", "u"], ["ode"], opts),
        "derivatives": ca.Function(pre + "derivatives", [x, u], [ode, Jx, Ju], ["x", "u"],
                                   ["ode", "dfdx", "dfdu"], opts),
    }
    steps = {}

    def step(h=STEP_S):
        # one SX graph: CSE shares f(x_n) with J and everything that depends on u only
        # (activation and fusimotor maps) between the two stages, which makes it faster than
        # the same step as MX glue around separate f, J and LU functions
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
            raise ParameterError(f"step h = {h!r} s; expected a positive step in s (e.g. 1e-3)")
        if h not in steps:
            lu = SparseLU(ca.SX.eye(nx) - ROS2_GAMMA * h * Jx)  # one factorisation, two solves
            k1 = lu.solve(ode)
            k2 = lu.solve(core["ode"](x + h * k1, u) - 2 * k1)
            steps[h] = ca.Function(pre + "step", [x, u], [x + 1.5 * h * k1 + 0.5 * h * k2], ["x", "u"],
                                   ["x_next"], opts)
        return steps[h]

    core["step"] = step
    return core


def symbolic_functions(arm, h: float = STEP_S, functions=None) -> dict[str, ca.Function]:
    """The exported functions as ``casadi.Function`` objects, keyed by short name (module doc),
    named ``armocp_<config>_<name>`` as in the C code.

    Apart from the step, the model's graph is in two SX functions (:func:`_core`: ``ode`` and
    ``derivatives``); ``f``, ``dfdx``, ``dfdu``, ``equilibrium`` and ``jac_..._ode`` are MX
    functions calling them, so the C holds those expressions once (shorter compiles).  The
    step is one SX graph of its own, for speed."""
    _check_ode_arm(arm)
    wanted = _check_functions(functions)
    core, pre, nq = _core(arm), _prefix(arm), arm.nq
    X, U = ca.MX.sym("x", arm.nx), ca.MX.sym("u", arm.nu)
    f0, jx, ju = core["derivatives"](X, U)
    out = {}
    if "f" in wanted:
        out["f"] = ca.Function(pre + "f", [X, U], [core["ode"](X, U)], ["x", "u"], ["xdot"])
    if "h" in wanted:
        x, u = arm.dae["x"], arm.dae["p"]
        out["h"] = ca.Function(pre + "h", [x, u], [arm.h(x, u)], ["x", "u"], ["y"], {"cse": True})
    if "dfdx" in wanted:
        out["dfdx"] = ca.Function(pre + "dfdx", [X, U], [jx], ["x", "u"], ["dfdx"])
    if "dfdu" in wanted:
        out["dfdu"] = ca.Function(pre + "dfdu", [X, U], [ju], ["x", "u"], ["dfdu"])
    if "equilibrium" in wanted:
        at_rest = ca.vertcat(X[:nq], ca.MX.zeros(nq), X[2 * nq:])
        out["equilibrium"] = ca.Function(pre + "equilibrium", [X, U], [core["ode"](at_rest, U)[nq:]],
                                         ["x", "u"], ["residual"])
    if "step" in wanted or "steps" in wanted:
        step = core["step"](h)
        if "step" in wanted:
            out["step"] = step
        if "steps" in wanted:
            out["steps"] = step.mapaccum(pre + "steps", n_steps_per_second(h), ["x"], ["x_next"])
    if "ode" in wanted:
        out["ode"] = core["ode"]
    return out


def ode_jacobian(arm) -> ca.Function:
    """``jac_armocp_<config>_ode``: the Jacobian of ``ode`` in the form ``casadi.external``
    looks for (inputs x, u, out_ode; outputs jac_ode_x, jac_ode_u), calling ``derivatives``."""
    core, nx = _core(arm), arm.nx
    X, U, out_ode = ca.MX.sym("x", arm.nx), ca.MX.sym("u", arm.nu), ca.MX.sym("out_ode", ca.Sparsity(nx, 1))
    _, jx, ju = core["derivatives"](X, U)
    return ca.Function("jac_" + core["ode"].name(), [X, U, out_ode], [jx, ju], ["x", "u", "out_ode"],
                       ["jac_ode_x", "jac_ode_u"])


def n_steps_per_second(h: float = STEP_S) -> int:
    """Steps in the exported ``steps`` loop: 1 s of simulated time."""
    return max(1, int(round(1.0 / h)))


def _prefix(arm) -> str:
    cfg = re.sub(r"[^A-Za-z0-9_]", "_", arm.config)
    return f"armocp_{cfg}_"


def _check_ode_arm(arm):
    if getattr(arm, "massless", False):
        raise ParameterError("C export supports the ODE arm (massless=False) only; this arm is the massless DAE")


def _check_functions(functions):
    if functions is None:
        return list(FUNCTIONS)
    names = [functions] if isinstance(functions, str) else list(functions)
    unknown = [n for n in names if n not in FUNCTIONS]
    if unknown or not names:
        raise UnknownNameError(f"functions {unknown or names!r}: expected a non-empty selection of {list(FUNCTIONS)}")
    return [n for n in FUNCTIONS if n in names]


# ---------------------------------------------------------------------------------- compiler
def find_compiler() -> str:
    """Path of the system C compiler: ``$CC`` if set, else ``cc``, ``gcc`` or ``clang`` on PATH.

    Raises :class:`~armocp.errors.BuildError` (naming what was looked for) when there is none."""
    path, where = find_tool("CC", ("cc", "gcc", "clang"))
    if path is None:
        raise BuildError(f"no C compiler: {where} (PATH={os.environ.get('PATH', '')!r}); {INSTALL_HINT}")
    return path


def find_tool(variable: str, names) -> tuple[str | None, str]:
    """(path, "") of ``$variable`` if set, else of the first of ``names`` on PATH; or (None,
    what was looked for), for the caller's error message."""
    chosen = os.environ.get(variable)
    for name in [chosen] if chosen else names:
        path = shutil.which(name)
        if path:
            return path, ""
    where = (f"{variable}={chosen!r} is not an executable on PATH" if chosen
             else f"none of {', '.join(names)} is on PATH")
    return None, where


def _compile(cc: str, sources, library: Path, opt: str = CFLAGS[0]) -> tuple[list[list[str]], float]:
    """Compile C ``sources`` into the shared ``library`` (``cc -O2 -ffp-contract=off -fPIC``,
    or the optimisation flags ``opt``, separated by spaces, given after :data:`FP_FLAGS` so that
    they may override it): one command for one source; several are compiled
    concurrently to objects and linked (the step and the rest of the model are two large
    files: this halves the wall time on two cores)."""
    sources = [Path(s) for s in ([sources] if isinstance(sources, (str, Path)) else sources)]
    flags = (*FP_FLAGS, *opt.split(), CFLAGS[1])  # compile flags (opt may override FP_FLAGS); CFLAGS[2] links
    if len(sources) == 1:
        cmds = [[cc, *flags, CFLAGS[2], str(sources[0]), "-o", str(library), "-lm"]]
        link = None
    else:
        objs = [library.with_name(src.stem + ".o") for src in sources]
        cmds = [[cc, *flags, "-c", str(src), "-o", str(obj)] for src, obj in zip(sources, objs)]
        link = [cc, CFLAGS[2], *flags, *map(str, objs), "-o", str(library), "-lm"]
    t0 = time.perf_counter()
    procs = []
    try:
        try:
            procs = [(cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
                     for cmd in cmds]
        except OSError as exc:
            raise BuildError(f"could not run the C compiler {cc!r}: {exc}; {INSTALL_HINT}") from exc
        for cmd, proc in procs:
            _check_compiler(cmd, proc.communicate()[0], proc.returncode)
        if link:
            proc = subprocess.run(link, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            _check_compiler(link, proc.stdout, proc.returncode)
            cmds.append(link)
    finally:
        for _, proc in procs:  # interrupted: do not leave compilers running
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return cmds, time.perf_counter() - t0


def _check_compiler(cmd, output, returncode):
    if returncode != 0:
        tail = "\n".join((output or "").strip().splitlines()[-15:])
        raise BuildError(f"C compilation failed (exit {returncode}): {' '.join(cmd)}\n{tail}")


def _writable_dir(out_dir) -> Path:
    out = Path(out_dir).expanduser()
    if out.exists() and not out.is_dir():
        raise BuildError(f"output directory {str(out)!r} is not a directory; expected a writable directory path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BuildError(f"output directory {str(out)!r} is not writable: cannot create it ({exc}); "
                         "expected a writable directory path") from exc
    if not out.is_dir():
        raise BuildError(f"output directory {str(out)!r} is not a directory; expected a writable directory path")
    return out


# ---------------------------------------------------------------------------------- export
def export_c(arm, out_dir, functions=None, *, h: float = STEP_S, example=None, compile: bool = True) -> Path:
    """Generate C for ``arm``'s functions (module doc), compile it into a shared library and
    return the library's path.

    - ``functions``: a subset of :data:`FUNCTIONS` (default all).
    - ``h``: the integrator step in s (default 1 ms).
    - ``example``: the C example's run, a dict with ``q`` (rad, default mid-range), ``alpha``,
      ``gamma_stat``, ``gamma_dyn`` (dimensionless, as :meth:`VirtualArm.inputs`) and ``t_end``
      (s); the initial state is ``arm.steady_state`` there (default :data:`EXAMPLE`).
    - ``compile=False`` writes the sources only (no compiler needed) and returns the C file.

    Everything is written into a temporary directory inside ``out_dir`` and moved into place
    only after the compiler succeeded, so a failed or interrupted export leaves a previous good
    export untouched.  Raises :class:`~armocp.errors.BuildError` when there is no C compiler,
    ``out_dir`` is not writable or compilation fails.
    """
    _check_ode_arm(arm)
    _check_functions(functions)
    cc = find_compiler() if compile else None  # refuse before any work
    out = _writable_dir(out_dir)
    _remove_stale_stages(out)
    try:
        stage = Path(tempfile.mkdtemp(prefix=".armocp-export-", dir=out))
    except OSError as exc:
        raise BuildError(f"output directory {str(out)!r} is not writable ({exc}); expected a writable directory") from exc
    try:
        fns = symbolic_functions(arm, h, functions)
        base = _prefix(arm)[:-1]  # armocp_<config>
        # two translation units: the step (one large straight-line function) and the rest
        units = {base: [k for k in fns if k not in ("step", "steps")],
                 base + "_step": [k for k in fns if k in ("step", "steps")]}
        units = {name: keys for name, keys in units.items() if keys}
        for name, keys in units.items():
            cg = ca.CodeGenerator(name + ".c", {"with_header": True})
            for k in keys:
                cg.add(fns[k])
                if k == "ode":
                    cg.add(ode_jacobian(arm))  # jac_<ode>: casadi.external hands it to CVODES
            cg.generate(str(stage) + os.sep)
        c_files = [stage / (name + ".c") for name in units]
        (stage / (base + "_model.h")).write_text(_model_header(arm, fns, base, h, list(units)))
        (stage / (base + "_example.h")).write_text(_example_header(arm, base, example))
        files = [*(f.name for f in c_files), *(name + ".h" for name in units), base + "_model.h", base + "_example.h"]
        manifest = {
            "config": arm.config, "muscles": list(arm.muscles), "joints": list(arm.joints),
            "armocp_version": __version__, "casadi_version": ca.__version__,
            "step_s": h, "n_steps": n_steps_per_second(h) if "steps" in fns else None,
            "method": "ROS2 (Verwer et al. 1999), gamma = 1 + 1/sqrt(2), exact Jacobian, sparse LU",
            "functions": {k: fn.name() for k, fn in fns.items()},
            "nx": arm.nx, "nu": arm.nu, "ny": len(arm.y_names),
            "x_names": list(arm.x_names), "u_names": list(arm.u_names), "y_names": list(arm.y_names),
            "residual_names": equilibrium_names(arm),
            "c_sources": {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in c_files},
        }
        if compile:
            lib_name = f"lib{base}.so"
            cmds, seconds = _compile(cc, c_files, stage / lib_name)
            files.append(lib_name)
            manifest.update(library=lib_name, library_sha256=file_sha256(stage / lib_name),
                            compile_time_s=round(seconds, 3),
                            compile_commands=[[Path(c[0]).name, *(Path(a).name if a.startswith(str(stage)) else a
                                                                   for a in c[1:])] for c in cmds])
            result = out / lib_name
        else:
            result = out / c_files[0].name
        files.append(base + ".json")  # last: its presence marks a complete export
        manifest["files"] = files
        (stage / (base + ".json")).write_text(json.dumps(manifest, indent=1))
        for name in files:
            os.replace(stage / name, out / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return result


def _remove_stale_stages(out: Path, age_s: float = 6 * 3600.0, prefix: str = ".armocp-export-"):
    """Staging directories of exports (or cache builds) killed hard (no cleanup ran), older
    than ``age_s`` s (younger ones may belong to a build running now)."""
    now = time.time()
    for p in out.glob(prefix + "*"):
        try:
            if p.is_dir() and now - p.stat().st_mtime > age_s:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def _ident(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", name)


def _c_string_list(var: str, items) -> str:
    body = ",\n".join(f'  "{s}"' for s in items)
    return f"static const char *const {var}[] = {{\n{body}\n}};\n"


def _model_header(arm, fns, base: str, h: float, units) -> str:
    guard = base.upper() + "_MODEL_H"
    res_names = equilibrium_names(arm)
    lines = [
        f"/* {base}_model.h: layout of the exported virtual arm '{arm.config}' (armocp {__version__},",
        f" * CasADi {ca.__version__}).  Generated by armocp.export_c; do not edit.",
        " *",
        f" * muscles: {' '.join(arm.muscles)};  joints: {' '.join(arm.joints)}",
        " * Units: angles rad, angular velocities rad/s, fascicle lengths m, forces N, afferents",
        " * pulses/s, inputs (alpha, gamma) dimensionless in [0, 1]; see the name arrays below.",
        " *",
        " * Every function has CasADi's calling convention (see the declarations in",
        f" * {' and '.join(u + '.h' for u in units)}): int fn(const casadi_real** arg, casadi_real** res, casadi_int* iw,",
        " * casadi_real* w, int mem), with work sizes from fn_work(); dense vectors in the",
        " * orders below; dfdx and dfdu are sparse (compressed column, pattern from",
        " * fn_sparsity_out(0)).  step(x, u) advances x by ARMOCP_STEP_S seconds (ROS2, u held).",
        " */",
        f"#ifndef {guard}", f"#define {guard}", *(f'#include "{u}.h"' for u in units), "",
        f'#define ARMOCP_CONFIG "{arm.config}"',
        f"#define ARMOCP_NX {arm.nx}", f"#define ARMOCP_NU {arm.nu}", f"#define ARMOCP_NY {len(arm.y_names)}",
        f"#define ARMOCP_NQ {arm.nq}", f"#define ARMOCP_NR {len(res_names)}  /* equilibrium residual rows */",
        f"#define ARMOCP_NMUSCLES {len(arm.muscles)}",
        f"#define ARMOCP_STEP_S {h!r}  /* s */", "",
    ]
    for k, fn in fns.items():
        lines.append(f"#define ARMOCP_{k.upper()} {fn.name()}")
        lines.append(f"#define ARMOCP_{k.upper()}_WORK {fn.name()}_work")
    if "steps" in fns:
        lines.append(f"#define ARMOCP_N_STEPS {n_steps_per_second(h)}  /* steps() runs this many steps */")
    lines.append("")
    for what, names in (("X", arm.x_names), ("U", arm.u_names), ("Y", arm.y_names), ("R", res_names)):
        lines += [f"#define ARMOCP_{what}_{_ident(n)} {i}" for i, n in enumerate(names)]
        lines.append("")
    lines.append(_c_string_list("ARMOCP_X_NAMES", arm.x_names))
    lines.append(_c_string_list("ARMOCP_X_UNITS", [arm.unit(n) for n in arm.x_names]))
    lines.append(_c_string_list("ARMOCP_U_NAMES", arm.u_names))
    lines.append(_c_string_list("ARMOCP_Y_NAMES", arm.y_names))
    lines.append(_c_string_list("ARMOCP_Y_UNITS", [arm.unit(n) for n in arm.y_names]))
    lines.append(_c_string_list("ARMOCP_R_NAMES", res_names))
    lines.append(f"#endif /* {guard} */\n")
    return "\n".join(lines)


def example_setup(arm, example=None) -> tuple[np.ndarray, np.ndarray, float]:
    """The C example's initial state, inputs and duration (s): ``arm.steady_state`` at
    ``example["q"]`` (rad; default the middle of the joint ranges) with constant alpha and
    gamma (defaults :data:`EXAMPLE`)."""
    ex = dict(EXAMPLE)
    ex.update(example or {})
    q = ex.get("q")
    if q is None:
        q = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    t_end = float(ex["t_end"])
    if not (math.isfinite(t_end) and t_end > 0):
        raise ParameterError(f"example t_end = {t_end!r} s; expected a positive duration in s")
    x0 = arm.steady_state(q, ex["alpha"], ex["gamma_stat"], ex["gamma_dyn"])
    u = arm.inputs(ex["alpha"], ex["gamma_stat"], ex["gamma_dyn"])
    return x0, u, t_end


def _c_array(var: str, values) -> str:
    body = ",\n".join(f"  {v!r}" for v in map(float, values))
    return f"static const casadi_real {var}[] = {{\n{body}\n}};\n"


def _example_header(arm, base: str, example) -> str:
    x0, u, t_end = example_setup(arm, example)
    guard = base.upper() + "_EXAMPLE_H"
    return "\n".join([
        f"/* {base}_example.h: the standalone example's run (generated by armocp.export_c).",
        " * x0: arm.steady_state at the joint angles below with the constant inputs u, so",
        " * muscles and spindles start settled; the skeleton moves if the net torque is not 0. */",
        f"#ifndef {guard}", f"#define {guard}", f'#include "{base}_model.h"',
        f"#define ARMOCP_EXAMPLE_T_END {t_end!r}  /* s */",
        "/* initial joint angles (rad): " + ", ".join(f"{j} {v!r}" for j, v in zip(arm.joints, x0[:arm.nq])) + " */",
        _c_array("ARMOCP_EXAMPLE_X0", x0), _c_array("ARMOCP_EXAMPLE_U", u),
        f"#endif /* {guard} */\n"])


# ---------------------------------------------------------------------------------- loading
def load_compiled(path) -> dict[str, ca.Function]:
    """The functions of an export as ``casadi.external`` Functions, keyed by short name
    (``"f"``, ``"h"``, ``"dfdx"``, ``"dfdu"``, ``"equilibrium"``, ``"step"``, ``"steps"``,
    ``"ode"``: whichever were exported).

    ``path``: the shared library written by :func:`export_c`, or its directory if it holds one
    export.  The manifest ``armocp_<config>.json`` next to the library names the functions.
    The library's SHA-256 must be the one the manifest recorded when it was built; otherwise
    (truncated, altered) it is refused with a :class:`~armocp.errors.BuildError`, not loaded.
    Note: a process keeps the first library it loaded from a path; load a re-export in a new process.
    """
    p = Path(path).expanduser()
    if p.is_dir():
        manifests = sorted(p.glob("armocp_*.json"))
        if len(manifests) != 1:
            raise BuildError(f"{str(p)!r} holds {len(manifests)} exports ({[m.name for m in manifests]}); "
                             "expected exactly one, or pass the library path (lib<name>.so)")
        manifest_path = manifests[0]
    else:
        if not p.is_file():
            raise BuildError(f"no compiled library at {str(p)!r}; expected a path written by armocp.export_c")
        stem = p.name[3:] if p.name.startswith("lib") else p.name
        manifest_path = p.with_name(stem.rsplit(".", 1)[0] + ".json")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as exc:
        raise BuildError(f"cannot read the export manifest {str(manifest_path)!r}: {exc}") from exc
    if "library" not in manifest:
        raise BuildError(f"the export in {str(manifest_path.parent)!r} was written without compiling (compile=False)")
    lib = manifest_path.with_name(manifest["library"])
    if not lib.is_file():
        raise BuildError(f"the manifest {manifest_path.name} names {lib.name}, which does not exist")
    recorded = manifest.get("library_sha256")
    if not recorded:
        raise BuildError(f"the manifest {manifest_path.name} records no SHA-256 of {lib.name} (an export of an "
                         "older armocp); re-export it to load it")
    actual = file_sha256(lib)
    if actual != recorded:  # never load it: a truncated or altered library crashes or computes wrong values
        raise BuildError(f"refusing to load {str(lib)!r}: its SHA-256 {actual[:12]}... is not the "
                         f"{recorded[:12]}... recorded in {manifest_path.name} when it was built (truncated or "
                         "altered); re-export it")
    if manifest.get("casadi_version") != ca.__version__:
        raise BuildError(f"{lib.name} was generated with CasADi {manifest.get('casadi_version')}, this is "
                         f"CasADi {ca.__version__}; re-export it")
    try:
        return {k: ca.external(name, str(lib)) for k, name in manifest["functions"].items()}
    except RuntimeError as exc:
        raise BuildError(f"cannot load {str(lib)!r}: {str(exc).strip().splitlines()[-1]}") from exc


# ---------------------------------------------------------------------------------- cached ODE
def cache_dir() -> Path:
    """Per-user cache of compiled ODE libraries: ``$ARMOCP_CACHE``, else
    ``$XDG_CACHE_HOME/armocp``, else ``~/.cache/armocp``."""
    if os.environ.get("ARMOCP_CACHE"):
        return Path(os.environ["ARMOCP_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "armocp"


def cached_library(functions, name: str, opt: str = CFLAGS[0]) -> dict[str, ca.Function]:
    """The CasADi ``functions`` compiled to C, as ``casadi.external`` Functions keyed by name.

    Compiled once per machine: the shared library is cached in :func:`cache_dir` as
    ``<name>-<key>.so``, the key a hash of the armocp and CasADi versions, the compiler
    flags (``opt``, the optimisation flag, and :data:`FP_FLAGS`) and the generated C, so any
    change of the expression graphs
    builds a new one.  Each function is a C file of its own (compiled concurrently), built in a
    temporary directory and renamed into place (atomic: concurrent builders produce the
    same file).  The cache directory is private to the user (0700); each library's SHA-256 is
    recorded beside it (``.so.sha256``) when it is built, and a library that does not match
    it, or that another user could have written (not the user's, group- or world-writable),
    is never loaded but rebuilt (:func:`library_doubt`).  Raises
    :class:`~armocp.errors.BuildError` without a C compiler, with an unwritable cache or when
    the compiler fails."""
    functions = list(functions)
    return _cached(_sources(functions), name, opt, [fn.name() for fn in functions])


def _sources(functions) -> dict[str, str]:
    """The generated C of each Function, by its name (a file of its own)."""
    out = {}
    for fn in functions:
        cg = ca.CodeGenerator(fn.name() + ".c")
        cg.add(fn)
        out[fn.name()] = cg.dump()
    return out


def _warn_not_compiled(what: str, exc: BuildError) -> None:
    warnings.warn(f"{what} not compiled ({exc}); they run in CasADi's virtual machine, several times "
                  "slower (compiled=False chooses that explicitly)", RuntimeWarning, stacklevel=4)


def compiled_or_symbolic(functions, name: str, what: str, opt: str = "-O1") -> tuple[tuple, bool]:
    """``functions`` compiled by :func:`cached_library` (library ``name``), or -- when that is
    impossible: no C compiler, an unwritable cache, a failed compilation -- the functions
    themselves, run by CasADi's virtual machine, with a RuntimeWarning naming the reason
    (``what``: what the functions are, for that message).  Returns (functions, compiled)."""
    functions = tuple(functions)
    try:
        lib = cached_library(functions, name, opt)
    except BuildError as exc:
        _warn_not_compiled(what, exc)
        return functions, False
    return tuple(lib[fn.name()] for fn in functions), True


def _cached(sources, name: str, opt: str, exported, key_text: str | None = None) -> dict[str, ca.Function]:
    lib = cached_c_library(sources, name, opt, key_text=key_text)
    try:
        return {n: ca.external(n, str(lib)) for n in exported}
    except RuntimeError as exc:
        raise BuildError(f"cannot load the cached library {str(lib)!r}: {exc}; delete it to rebuild") from exc


def compiled_or_symbolic_from(key_text: str, build, names, name: str, what: str,
                              opt: str = "-O1") -> tuple[tuple, bool]:
    """:func:`compiled_or_symbolic` for functions that are slow to build: the library is
    keyed by ``key_text`` -- a text that determines the functions completely, e.g. the
    serialised Function they are derived from and the source of the code that derives them --
    instead of by their generated C, so that a cached library is loaded without building them.
    ``build()`` returns the Functions named ``names`` (in that order); it is called only when
    the library must be compiled, or when it cannot be (then its Functions are returned, run by
    CasADi's virtual machine, with a RuntimeWarning).  Returns (functions, compiled)."""
    built = []

    def sources():
        built[:] = build()
        return _sources(built)

    try:
        lib = _cached(sources, name, opt, list(names), key_text=key_text)
    except BuildError as exc:
        _warn_not_compiled(what, exc)
        return tuple(built or build()), False
    return tuple(lib[n] for n in names), True


def cached_c_library(sources, name: str, opt: str = CFLAGS[0], *, key_text: str | None = None) -> Path:
    """C ``sources`` (file stem -> C text) compiled once per machine into the cache of
    :func:`cached_library` (same key, build and atomic rename); returns the library's path
    (for ``ctypes``).  ``key_text``: the library is keyed by this text instead of the C
    (see :func:`compiled_or_symbolic_from`), and ``sources`` may then be a callable that
    returns them, called only when the library is built.  Raises
    :class:`~armocp.errors.BuildError` as :func:`cached_library` does."""
    if key_text is None:
        text = "\n".join(f"// {k}\n{v}" for k, v in sources.items())
    else:
        text = "keyed by its inputs\n" + key_text
    flags = " ".join((opt, *FP_FLAGS))
    key = hashlib.sha256(f"armocp {__version__}\ncasadi {ca.__version__}\n{flags}\n{text}".encode()).hexdigest()[:16]
    directory = cache_dir()
    lib = directory / f"{name}-{key}.so"
    if lib.is_file() or lib.is_symlink():
        doubt = library_doubt(lib)
        if doubt:  # never load it: rebuild in its place
            print(f"armocp: not loading the cached {lib.name}: {doubt}; rebuilding it", file=sys.stderr, flush=True)
            for p in (lib, _hash_file(lib)):
                try:
                    p.unlink(missing_ok=True)
                except OSError as exc:
                    raise BuildError(f"cannot remove the untrusted cached library {str(p)!r} ({exc}); "
                                     "delete it or set ARMOCP_CACHE to a directory of your own") from exc
    if not lib.is_file():
        cc = find_compiler()
        # a one-time wait: say what it is
        print(f"armocp: compiling {name} (once per machine, cached in {directory})", file=sys.stderr, flush=True)
        _private_dir(directory)
        _remove_stale_stages(directory, prefix=".build-", age_s=3600.0)
        try:
            tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=directory))
        except OSError as exc:
            raise BuildError(f"cache directory {str(directory)!r} is not writable ({exc}); set ARMOCP_CACHE "
                             "to a writable directory") from exc
        try:
            c_files = []
            for stem, src in (sources() if callable(sources) else sources).items():
                c_files.append(tmp / (stem + ".c"))
                c_files[-1].write_text(src)
            _compile(cc, c_files, tmp / lib.name, opt)
            os.chmod(tmp / lib.name, 0o700)
            digest = file_sha256(tmp / lib.name)
            # the library, then its hash: a build killed in between leaves a library without
            # a hash, which is not trusted (rebuilt), never a hash of something else
            os.replace(tmp / lib.name, lib)
            (tmp / "sha256").write_text(digest + "\n")
            os.replace(tmp / "sha256", _hash_file(lib))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        doubt = library_doubt(lib)
        if doubt:
            raise BuildError(f"the library just built, {str(lib)!r}, does not verify: {doubt}")
    return lib


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _hash_file(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _private_dir(directory: Path) -> None:
    """The cache directory, created private to the user (0700); an existing one must be the
    user's and is made private (the cache holds native code this process loads)."""
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = directory.stat()
    except OSError as exc:
        raise BuildError(f"cache directory {str(directory)!r} is not writable ({exc}); set ARMOCP_CACHE "
                         "to a writable directory") from exc
    if st.st_uid != os.getuid():
        raise BuildError(f"cache directory {str(directory)!r} belongs to another user (uid {st.st_uid}); "
                         "set ARMOCP_CACHE to a directory of your own")
    if st.st_mode & 0o077:
        try:
            os.chmod(directory, 0o700)
        except OSError as exc:
            raise BuildError(f"cannot make the cache directory {str(directory)!r} private ({exc})") from exc


def library_doubt(lib: Path) -> str:
    """Why the cached library ``lib`` must not be loaded ("" when it may): it (or its recorded
    hash) is a symbolic link, belongs to another user or is writable by group or others, or
    its bytes do not have the SHA-256 recorded when it was built (truncated, altered)."""
    for p in (lib, _hash_file(lib)):
        try:
            st = p.lstat()
        except FileNotFoundError:
            return f"{p.name} is missing" if p != lib else "it is missing"
        if not p.is_file() or p.is_symlink():
            return f"{p.name} is not a regular file"
        if st.st_uid != os.getuid():
            return f"{p.name} belongs to another user (uid {st.st_uid})"
        if st.st_mode & 0o022:
            return f"{p.name} is writable by group or others (mode {st.st_mode & 0o777:o})"
    recorded = _hash_file(lib).read_text().strip()
    actual = file_sha256(lib)
    if actual != recorded:
        return f"its SHA-256 {actual[:12]}... is not the recorded {recorded[:12]}... (truncated or altered)"
    return ""


def compiled_ode(arm) -> ca.Function:
    """The arm's ODE as compiled C, ready for ``casadi.integrator(..., "cvodes", fun, ...)``:
    the library's ``(x, u) -> ode`` (with its Jacobian ``jac_...`` in the same library, which
    CVODES uses) wrapped by :func:`dae_function` into the integrator's signature
    ``(t, x, z, p, u) -> (ode, alg, quad, zero)`` that CasADi 3.8 requires.

    Built once per arm object in a process and once per machine (:func:`cached_library`'s
    cache; the ODE and its Jacobian are one C file)."""
    _check_ode_arm(arm)
    return arm.derived("compiled ode", lambda: _build_compiled_ode(arm))


def _build_compiled_ode(arm) -> ca.Function:
    fn = symbolic_functions(arm, functions=["ode"])["ode"]
    name = fn.name()
    cg = ca.CodeGenerator(name + ".c")
    cg.add(fn)
    cg.add(ode_jacobian(arm))
    ext = _cached({name: cg.dump()}, name, CFLAGS[0], [name])[name]
    return dae_function(ext, arm.nx, arm.nu)


def dae_function(ode: ca.Function, nx: int, nu: int) -> ca.Function:
    """Wrap a Function ``(x, u) -> ode`` into the signature ``casadi.integrator`` requires
    (inputs ``t, x, z, p, u``, outputs ``ode, alg, quad, zero``; the empty ones of size 0).
    Derivatives go through ``ode``'s own (for an external: the library's ``jac_`` function)."""
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    ins = {"t": ca.MX.sym("t"), "x": x, "z": ca.MX(0, 1), "p": ca.MX(0, 1), "u": u}
    outs = {"ode": ode(x, u)}
    return ca.Function(ode.name() + "_dae", [ins[k] for k in ca.dyn_in()],
                       [outs.get(k, ca.MX(0, 1)) for k in ca.dyn_out()], ca.dyn_in(), ca.dyn_out())


# ---------------------------------------------------------------------------------- CLI
def cli_export(args) -> int:
    """``armocp export --config NAME --out DIR``: export and print the files written."""
    from .arm import VirtualArm
    from .io import writable_folder

    writable_folder(args.out)  # before the arm is built (OutputError: bad --out, exit 2)
    arm = VirtualArm(args.config)
    t0 = time.perf_counter()
    lib = export_c(arm, args.out)
    manifest = json.loads(lib.with_name(_prefix(arm)[:-1] + ".json").read_text())
    for name in manifest["files"]:
        print(lib.parent / name)
    print(f"armocp export: {arm.config} ({arm.nx} states, {arm.nu} inputs, {len(arm.y_names)} outputs), "
          f"compiled in {manifest['compile_time_s']:.1f} s, {time.perf_counter() - t0:.1f} s in all",
          file=sys.stderr)
    return 0
