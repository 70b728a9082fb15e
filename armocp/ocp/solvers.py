"""The NLP solvers of a dynamic problem: IPOPT (sparse KKT factorisation by MUMPS) or FATROP.

FATROP (Vanroye et al., 2023, "FATROP: a fast constrained optimal control problem solver for
robot trajectory optimization and control", IROS) is an interior-point method like IPOPT whose
linear algebra is a Riccati recursion over the stages of an optimal-control problem, dense
within a stage: its cost grows linearly with the number of stages and with the cube of a
stage's size.  It takes the NLP in stage form (CasADi's interface, ``structure_detection``
``"manual"``): the variables ordered [x_0 u_0 x_1 u_1 ... x_N] and the constraints stage by
stage, first the gap-closing rows ``x_k+1 - F_k(x_k, u_k) = 0`` (coefficient exactly 1 on
x_k+1), then the stage's other rows, which may involve x_k and u_k only; the Lagrangian
Hessian must not couple two stages.  :func:`fatrop_structure` checks this of a transcription
and gives the stage sizes.

IPOPT options given to a FATROP problem are translated where FATROP has the same option
(:data:`IPOPT_TO_FATROP`) and dropped where it has none (MUMPS', the barrier strategy: FATROP
updates the barrier monotonically; the warm-start flags).
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np

from ..errors import ParameterError

__all__ = ["SOLVERS", "FATROP_DEFAULTS", "IPOPT_TO_FATROP", "check_solver", "fatrop_options", "fatrop_structure", "status_text",
           "solver_function", "load_ipopt", "BLAS_THREAD_TIMEOUT"]

#: the NLP solvers a dynamic problem can be solved with
SOLVERS = ("ipopt", "fatrop")
#: FATROP's options for a dynamic problem: IPOPT's tolerances of the transcription
FATROP_DEFAULTS = {"tolerance": 1e-8, "constr_viol_tol": 1e-9, "max_iter": 1000, "print_level": 0}
#: IPOPT option -> the FATROP option of the same meaning
IPOPT_TO_FATROP = {"tol": "tolerance", "constr_viol_tol": "constr_viol_tol", "max_iter": "max_iter",
                   "mu_init": "mu_init", "bound_push": "bound_push", "bound_frac": "bound_frac",
                   "acceptable_tol": "tol_acceptable", "acceptable_iter": "acceptable_iter",
                   "print_level": "print_level"}


#: how long (log2 of CPU cycles) an idle OpenBLAS thread of MUMPS waits busily for work
#: before it sleeps (``OPENBLAS_THREAD_TIMEOUT``, read when the library loads; OpenBLAS's
#: own default, 28, is ~0.1 s): at once, so that between MUMPS's BLAS calls the second
#: thread does not spin on a core -- on the reach at 50 intervals ~40 % less CPU time at the
#: same wall time (docs/performance.md).  A value in the environment is kept.
BLAS_THREAD_TIMEOUT = "4"
_LOADED: list = []      # [True] once the plugin is loaded


def load_ipopt() -> None:
    """Load CasADi's IPOPT plugin (and with it MUMPS and its OpenBLAS) with
    :data:`BLAS_THREAD_TIMEOUT`, unless OpenBLAS's timeout is set in the environment; the
    environment is left as it was.  Called before every IPOPT solver is created (a no-op once
    the plugin is loaded)."""
    if _LOADED:
        return
    saved = os.environ.get("OPENBLAS_THREAD_TIMEOUT")
    os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", BLAS_THREAD_TIMEOUT)
    try:
        ca.load_nlpsol("ipopt")
    finally:
        if saved is None:
            del os.environ["OPENBLAS_THREAD_TIMEOUT"]
    _LOADED.append(True)


def check_solver(name) -> str:
    """``name`` if it is one of :data:`SOLVERS`, else a ParameterError; FATROP also needs a
    CasADi built with it."""
    if name not in SOLVERS:
        raise ParameterError(f"solver {name!r}; expected one of {list(SOLVERS)}")
    if name == "fatrop" and not ca.has_nlpsol("fatrop"):
        raise ParameterError("solver 'fatrop': this CasADi has no FATROP plugin (casadi.has_nlpsol('fatrop') is False)")
    return name


def fatrop_options(ipopt: dict, fatrop: dict | None = None) -> dict:
    """FATROP's options: :data:`FATROP_DEFAULTS`, the IPOPT options translated by
    :data:`IPOPT_TO_FATROP` (the others dropped), then FATROP's own ``fatrop``."""
    opts = dict(FATROP_DEFAULTS)
    for key, value in ipopt.items():
        if key in IPOPT_TO_FATROP:
            opts[IPOPT_TO_FATROP[key]] = value
    opts.update(fatrop or {})
    return opts


def fatrop_structure(stage_of_var, jac_sparsity, hess_sparsity, row_stage, gap_rows, x_sizes, row_names):
    """FATROP's stage sizes {N, nx, nu, ng} of an NLP already in stage order, after checking it.

    ``stage_of_var[i]``: the stage of variable i (non-decreasing); ``row_stage[r]``: the
    stage a constraint row belongs to (non-decreasing); ``gap_rows``: boolean, the
    gap-closing rows (each stage's first ``x_sizes[k+1]``); ``x_sizes[k]``: the number of
    stage k's first variables that are its state; ``row_names(r)``: the name of row r's
    constraint group, for the error of a row that involves another stage's variables."""
    stage_of_var, row_stage = np.asarray(stage_of_var, int), np.asarray(row_stage, int)
    N = int(stage_of_var.max())
    nvar = np.bincount(stage_of_var, minlength=N + 1)
    nx = [int(v) for v in x_sizes]
    nu = [int(nvar[k] - nx[k]) for k in range(N + 1)]
    ng = [int(np.sum((row_stage == k) & ~gap_rows)) for k in range(N + 1)]
    rows, cols = (np.asarray(v, int) for v in jac_sparsity.get_triplet())
    var_stage = stage_of_var[cols]
    # a gap-closing row of stage k reaches x_k+1, the next stage's state; any other row stays in its stage
    allowed = (var_stage == row_stage[rows]) | (gap_rows[rows] & (var_stage == row_stage[rows] + 1))
    if not allowed.all():
        r = int(rows[np.argmax(~allowed)])
        raise ParameterError(f"solver 'fatrop': the constraint {row_names(r)!r} involves the variables of stages "
                             f"{sorted(set(var_stage[rows == r].tolist()))}; FATROP takes constraints within one stage "
                             f"(a goal at a mesh point that reads the previous interval's controls, e.g. an output "
                             f"at the final time, does not fit): use solver='ipopt'")
    hr, hc = (np.asarray(v, int) for v in hess_sparsity.get_triplet())
    if np.any(stage_of_var[hr] != stage_of_var[hc]):
        i = int(np.argmax(stage_of_var[hr] != stage_of_var[hc]))
        raise ParameterError(f"solver 'fatrop': the objective or a constraint couples stages {stage_of_var[hr[i]]} "
                             f"and {stage_of_var[hc[i]]} in the Lagrangian Hessian (e.g. a free final time "
                             f"weighting every interval); FATROP needs it block diagonal by stage: use solver='ipopt'")
    return {"N": N, "nx": nx, "nu": nu, "ng": ng}


def solver_function(solver: str, nlp: dict, *, jac_g, hess_lag, ipopt: dict, fatrop: dict | None = None,
                    structure: dict | None = None):
    """The ``casadi.nlpsol`` of ``nlp``: IPOPT with the assembled derivatives ``jac_g``,
    ``hess_lag`` and its options ``ipopt``; or FATROP with the stage sizes ``structure``
    (:func:`fatrop_structure`) and :func:`fatrop_options`."""
    if solver == "ipopt":
        load_ipopt()
        return ca.nlpsol("collocation", "ipopt", nlp,
                         {"ipopt": ipopt, "print_time": False, "jac_g": jac_g, "hess_lag": hess_lag})
    return ca.nlpsol("collocation", "fatrop", nlp,
                     {"structure_detection": "manual", **structure, "fatrop": fatrop_options(ipopt, fatrop),
                      "print_time": False, "expand": False})


def status_text(stats: dict) -> str:
    """The solver's return status as text: IPOPT's own; FATROP's return flag (an integer in
    CasADi's statistics) as ``Solve_Succeeded`` when it succeeded, else ``return flag <n>``."""
    status = stats.get("return_status", "unknown")
    if isinstance(status, str):
        return status
    return "Solve_Succeeded" if stats.get("success", False) else f"return flag {status}"
