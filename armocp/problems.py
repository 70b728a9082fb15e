"""Problem files (TOML, ``problems/*.toml``) read into calls of the package.

Degrees appear only here, at the edge, in keys ending ``_deg``.  Every missing or
malformed field raises :class:`~armocp.errors.ModelFileError` naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path

from .errors import ArmocpError, ModelFileError
from .resources import data_path, load_toml


def problem_path(name_or_path) -> Path:
    """A problem file given as a path, or by name among the package's ``problems/``."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = Path(str(data_path("problems"))) / path.name
    if shipped.is_file():
        return shipped
    raise ModelFileError(f"problem file {str(name_or_path)!r} does not exist (nor does problems/{path.name} in the package)")


def _get(table: dict, key: str, where: str, kind=None, default=...):
    if key not in table:
        if default is not ...:
            return default
        raise ModelFileError(f"{where}: missing field {key!r}")
    value = table[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ModelFileError(f"{where}: field {key!r} must be a finite number, got {value!r}")
        return float(value)
    if kind is not None and not isinstance(value, kind):
        raise ModelFileError(f"{where}: field {key!r} must be a {kind.__name__}, got {value!r}")
    return value


def _per_muscle(table, key, where):
    """A drive (dimensionless): a number for every muscle or a {muscle: number} table; 0 if absent."""
    if key not in table:
        return 0.0
    value = table[key]
    if isinstance(value, dict):
        for m, v in value.items():
            _get(value, m, f"{where}, {key}", float)
        return {m: float(v) for m, v in value.items()}
    return _get(table, key, where, float)


def read_simulation(path) -> dict:
    """Read a simulation problem: returns {"arm": kwargs, "q0": rad list or dict, "inputs":
    kwargs of VirtualArm.inputs, "initial_inputs": the same for the initial steady state,
    "run": kwargs of simulate, "title": str}."""
    path = problem_path(path)
    data = load_toml(path)
    where = str(path)
    model = _get(data, "model", where, dict)
    arm = {"config": _get(model, "config", f"{where} [model]", str)}
    if "path_file" in model:  # a user's own musculotendon paths
        arm["path_file"] = _get(model, "path_file", f"{where} [model]", str)
    initial = _get(data, "initial", where, dict)
    q0_deg = _get(initial, "q_deg", f"{where} [initial]", dict)
    q0 = {j: math.radians(_get(q0_deg, j, f"{where} [initial] q_deg", float)) for j in q0_deg}
    inputs_t = _get(data, "inputs", where, dict)
    inputs = {k: _per_muscle(inputs_t, k, f"{where} [inputs]") for k in ("alpha", "gamma_stat", "gamma_dyn")}
    init_inputs = dict(inputs)
    if "alpha" in initial:
        init_inputs["alpha"] = _per_muscle(initial, "alpha", f"{where} [initial]")
    sim = _get(data, "simulation", where, dict)
    run = {"t_end": _get(sim, "t_end", f"{where} [simulation]", float),
           "dt": _get(sim, "dt", f"{where} [simulation]", float, 0.005),
           "rtol": _get(sim, "rtol", f"{where} [simulation]", float, 1e-6),
           "atol": _get(sim, "atol", f"{where} [simulation]", float, 1e-6)}
    return {"arm": arm, "q0": q0, "inputs": inputs, "initial_inputs": init_inputs, "run": run,
            "title": str(data.get("title", path.stem)), "path": str(path)}


def run_simulation(path, progress: bool = False):
    """Build the arm of a simulation problem, settle it at q0 and simulate.  Returns
    (arm, result, problem)."""
    from .arm import VirtualArm
    from .simulate import simulate

    problem = read_simulation(path)
    try:
        arm = VirtualArm(**problem["arm"])
        x0 = arm.steady_state(problem["q0"], **problem["initial_inputs"])
        u = arm.inputs(**problem["inputs"])
    except ArmocpError as exc:
        raise type(exc)(f"{problem['path']}: {exc}") from exc
    result = simulate(arm, u=u, x0=x0, progress=progress, **problem["run"])
    return arm, result, problem
