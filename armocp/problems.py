"""Problem files (TOML) of the kinds ``simulation`` and ``ladder``: their schemas and their
readers into calls of the package (:func:`run_simulation`; :func:`read_ladder`,
:func:`solve_ladders`).

Every file states ``kind = "simulation"`` or ``kind = "ladder"`` at its top and is validated
by :mod:`armocp.schema` against the schema below (unknown keys refused with the nearest valid
one), then against the arm it names (joints, muscles, joint ranges) before anything is built.
Degrees appear only here, at the edge, in keys ending ``_deg``.  Every error is a
:class:`~armocp.errors.ModelFileError` naming the file and the key.

A problem is a path; the package's own problems (``fig7``, ``stiffness_ladder``) are reached
only by name, through :func:`builtin`.  The readers return ``source``: the absolute path and
SHA-256 of the file that was read, which the results record.
"""

from __future__ import annotations

import difflib
import functools
import importlib
import math
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from . import checks, interrupts, schema
from .errors import ArmocpError, Interrupted, ModelFileError
from .resources import data_path

Drive = Annotated[float, Field(ge=0.0, le=1.0)]          # alpha, gamma: dimensionless in [0, 1]
PerMuscle = Drive | dict[str, Drive]                      # one value for all, or {muscle: value}
Positive = Annotated[float, Field(gt=0.0)]
Config = Literal["va6", "va15"]


# ---------------------------------------------------------------------------------- shipped
def builtins() -> list[str]:
    """Names of the problems shipped with the package (``armocp ... --builtin NAME``)."""
    return sorted(p.stem for p in data_path("problems").glob("*.toml"))


def builtin(name: str) -> Path:
    """Path of a shipped problem by name (``"fig7"`` or ``"fig7.toml"``)."""
    stem = str(name).removesuffix(".toml")
    names = builtins()
    if stem not in names:
        near = difflib.get_close_matches(stem, names, n=1)
        raise ModelFileError(f"no shipped problem {name!r}" + (f"; did you mean {near[0]!r}?" if near else "")
                             + f" (the package ships {', '.join(names)})")
    return data_path("problems", stem + ".toml")


def problem_path(name_or_path) -> Path:
    """A problem file named in another file (e.g. a sweep's base problem): a path that exists,
    or a shipped problem by its bare name (``"fig7"``, ``"fig7.toml"``: no directory part).
    A path with a directory part that does not exist is an error, never a shipped problem."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    if path.parent == Path(".") and path.stem in builtins():
        return builtin(path.stem)
    hint = f"; the package ships {path.stem!r}: name it without a directory" if path.stem in builtins() else ""
    raise ModelFileError(f"problem file {str(name_or_path)!r} does not exist{hint}")


def _load(path, kind: str):
    """Validated schema and source record of a problem file of ``kind``; a path that does not
    exist is an error, with a pointer to ``--builtin`` when a shipped problem has its name."""
    try:
        return schema.load(path, kind)
    except ModelFileError:
        p = Path(path)
        if not p.exists() and p.stem in builtins():
            raise ModelFileError(f"problem file {str(path)!r} does not exist; the package ships a problem "
                                 f"named {p.stem!r}: run it with --builtin {p.stem} "
                                 f"(Python: armocp.problems.builtin({p.stem!r}))") from None
        raise


@functools.lru_cache(maxsize=None)
def _arm_layout(config: str) -> tuple:
    """(joints, lower, upper (rad), muscles) of a configuration, from the URDF without building
    the arm's graph."""
    from .arm import CONFIGS, SUPPORTED
    from .skeleton import Skeleton, default_urdf

    sk = Skeleton.from_urdf(default_urdf(), dict(CONFIGS[config]["locked"]), gravity=SUPPORTED, name=config)
    return tuple(sk.joint_names), tuple(sk.lower), tuple(sk.upper), tuple(CONFIGS[config]["muscles"])


def _names(given, valid, where: str, what: str, require_all: bool = False):
    unknown = [n for n in given if n not in valid]
    if unknown:
        near = difflib.get_close_matches(unknown[0], valid, n=1)
        raise ModelFileError(f"{where}: unknown {what} {unknown[0]!r}" + (f"; did you mean {near[0]!r}?" if near else "")
                             + f" ({what}s of this arm: {', '.join(valid)})")
    missing = [n for n in valid if n not in given] if require_all else []
    if missing:
        raise ModelFileError(f"{where}: missing {what} {', '.join(map(repr, missing))} (every {what} of the "
                             f"arm needs a value: {', '.join(valid)})")


def _angles(q_deg: dict, config: str, where: str) -> dict:
    """{joint: rad} from a complete {joint: deg} table, each within its range (URDF precision)."""
    joints, lower, upper, _ = _arm_layout(config)
    _names(q_deg, joints, where, "joint", require_all=True)
    try:
        q = checks.joint_angles([math.radians(q_deg[j]) for j in joints], joints, lower, upper, f"{where}: joint angles")
    except ArmocpError as exc:
        raise ModelFileError(str(exc)) from None
    return dict(zip(joints, q.tolist()))


def check_angles(q_deg: dict, config: str, where: str) -> dict:
    """{joint: rad} from a complete {joint: deg} table of the standard configuration ``config``,
    each angle within its joint's range; a :class:`ModelFileError` naming ``where`` otherwise."""
    return _angles(q_deg, config, where)


def check_names(given, config: str, where: str, what: str) -> None:
    """Refuse names in ``given`` that are not joints (``what = "joint"``) or muscles
    (``"muscle"``) of the standard configuration ``config``, with the nearest valid one."""
    joints, _, _, muscles = _arm_layout(config)
    _names(given, joints if what == "joint" else muscles, where, what)


def _drives(value, config: str, where: str):
    if isinstance(value, dict):
        _names(value, _arm_layout(config)[3], where, "muscle")
        return dict(value)
    return value


def _path_file(model, problem_file: Path, where: str):
    if model.path_file is None:
        return None
    p = Path(model.path_file).expanduser()
    p = p if p.is_absolute() else problem_file.parent / p  # relative to the problem file
    if not p.is_file():
        raise ModelFileError(f"{where}: model.path_file = {model.path_file!r}: no such file ({p})")
    return str(p)


# ---------------------------------------------------------------------------------- simulation
class SimModel(schema.Strict):
    config: Config
    path_file: str | None = None        # musculotendon paths in the format of armocp/data/muscle_paths.toml


class SimInitial(schema.Strict):
    q_deg: dict[str, float]             # start posture, every joint (deg)
    alpha: PerMuscle | None = None      # drive the muscles are settled with (default: [inputs] alpha)


class SimInputs(schema.Strict):
    alpha: PerMuscle = 0.0
    gamma_stat: PerMuscle = 0.0
    gamma_dyn: PerMuscle = 0.0


class SimRun(schema.Strict):
    t_end: Positive                     # s
    dt: Positive = 0.005                # output interval, s
    rtol: Annotated[float, Field(gt=0.0, lt=1.0)] = 1e-6
    atol: Positive = 1e-6
    method: Literal["cvodes", "idas"] | None = None


@schema.register("simulation")
class SimulationFile(schema.Strict):
    """``kind = "simulation"``: an arm settled at a posture, then driven by constant inputs."""

    kind: Literal["simulation"]
    title: str | None = None
    model: SimModel
    initial: SimInitial
    inputs: SimInputs = SimInputs()
    simulation: SimRun


def read_simulation(path) -> dict:
    """Read a simulation problem: returns {"arm": kwargs, "q0": {joint: rad}, "inputs":
    kwargs of VirtualArm.inputs, "initial_inputs": the same for the initial steady state,
    "run": kwargs of simulate, "title": str, "path": str, "source": {path, sha256, kind}}."""
    f, source = _load(path, "simulation")
    where = str(path)
    cfg = f.model.config
    run = f.simulation
    if run.dt > run.t_end:
        raise ModelFileError(f"{where}: simulation.dt = {run.dt!r} s is longer than simulation.t_end = "
                             f"{run.t_end!r} s; expected 0 < dt <= t_end")
    try:  # before the arm is built: at least 12 signals per muscle (9 outputs, 3 inputs) per sample
        checks.output_size(round(run.t_end / run.dt) + 1, 12 * len(_arm_layout(cfg)[3]),
                           f"{where}: simulation.t_end = {run.t_end:g} s every simulation.dt = {run.dt:g} s",
                           at_least=True)
    except ArmocpError as exc:
        raise ModelFileError(str(exc)) from None
    arm = {"config": cfg}
    pf = _path_file(f.model, Path(path), where)
    if pf:
        arm["path_file"] = pf
    q0 = _angles(f.initial.q_deg, cfg, f"{where}: initial.q_deg")
    inputs = {k: _drives(getattr(f.inputs, k), cfg, f"{where}: inputs.{k}") for k in ("alpha", "gamma_stat", "gamma_dyn")}
    init_inputs = dict(inputs)
    if f.initial.alpha is not None:
        init_inputs["alpha"] = _drives(f.initial.alpha, cfg, f"{where}: initial.alpha")
    runkw = {"t_end": run.t_end, "dt": run.dt, "rtol": run.rtol, "atol": run.atol}
    if run.method is not None:
        runkw["method"] = run.method
    return {"arm": arm, "q0": q0, "inputs": inputs, "initial_inputs": init_inputs, "run": runkw,
            "title": f.title or Path(path).stem, "path": str(path), "source": source}


def run_simulation(path, progress: bool = False):
    """Build the arm of a simulation problem, settle it at q0 and simulate.  Returns
    (arm, result, problem); the result's settings record the problem file (``source``)."""
    from .arm import VirtualArm
    from .simulation import simulate

    problem = read_simulation(path)
    try:
        arm = VirtualArm(**problem["arm"])
        interrupts.checkpoint()
        x0 = arm.steady_state(problem["q0"], **problem["initial_inputs"])
        u = arm.inputs(**problem["inputs"])
    except Interrupted:
        raise
    except ArmocpError as exc:
        raise type(exc)(f"{problem['path']}: {exc}") from exc
    try:
        result = simulate(arm, u=u, x0=x0, progress=progress, **problem["run"])
    except ArmocpError as exc:
        partial = getattr(exc, "result", None)
        if partial is not None:
            partial.settings["problem_file"] = problem["source"]
        raise
    result.settings["problem_file"] = problem["source"]
    return arm, result, problem


# ---------------------------------------------------------------------------------- ladders
#: the hand position stated in the file must match the joint angles to this (m)
HAND_CHECK_M = 1e-3


class LadderModel(schema.Strict):
    config: Config
    smooth: bool | Positive = True      # sharpness of the muscle's smoothed switches (true: the default)
    path_file: str | None = None


class Hand(schema.Strict):
    x: float                            # m, anterior
    z: float                            # m, lateral


class Position(schema.Strict):
    q_deg: dict[str, float]
    hand_m: Hand


class LadderTable(schema.Strict):
    fractions: Annotated[list[Positive], Field(min_length=1)]   # of the stiffness capacity, increasing
    gamma: Drive                        # gamma_stat = gamma_dyn


class Check(schema.Strict):
    perturbation_deg: dict[str, float] = {}
    t_end: Positive = 8.0               # s
    tolerance_m: Positive = 1e-3


class GammaSweep(schema.Strict):
    gamma: Annotated[list[Drive], Field(min_length=1)] = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]


@schema.register("ladder")
class LadderFile(schema.Strict):
    """``kind = "ladder"``: static equilibria of increasing stiffness at hand positions."""

    kind: Literal["ladder"]
    title: str | None = None
    model: LadderModel
    positions: Annotated[dict[str, Position], Field(min_length=1)]
    ladder: LadderTable
    check: Check = Check()
    gamma_sweep: GammaSweep = GammaSweep()


def read_ladder(path) -> dict:
    """Read and validate a ladder problem file; angles converted to rad.  Returns a dict with
    ``arm`` (VirtualArm kwargs), ``positions`` {name: {"q": {joint: rad}, "hand": (x, z) m}},
    ``fractions``, ``gamma``, ``check`` {"dq": {joint: rad}, "t_end": s, "tolerance": m},
    ``gamma_sweep`` (list), ``title``, ``path``, ``source``."""
    f, source = _load(path, "ladder")
    where = str(path)
    cfg = f.model.config
    if f.model.smooth is False:
        raise ModelFileError(f"{where}: model.smooth = false; the optimiser needs the smooth muscle "
                             "(true or a positive sharpness, e.g. 100)")
    arm = {"config": cfg, "smooth": f.model.smooth}
    pf = _path_file(f.model, Path(path), where)
    if pf:
        arm["path_file"] = pf
    positions = {n: {"q": _angles(p.q_deg, cfg, f"{where}: positions.{n}.q_deg"), "hand": (p.hand_m.x, p.hand_m.z)}
                 for n, p in f.positions.items()}
    fr = list(f.ladder.fractions)
    if any(b <= a for a, b in zip(fr, fr[1:])):
        raise ModelFileError(f"{where}: ladder.fractions = {fr!r} must be positive and increasing")
    _names(f.check.perturbation_deg, _arm_layout(cfg)[0], f"{where}: check.perturbation_deg", "joint")
    check = {"dq": {j: math.radians(v) for j, v in f.check.perturbation_deg.items()},
             "t_end": f.check.t_end, "tolerance": f.check.tolerance_m}
    return {"arm": arm, "positions": positions, "fractions": fr, "gamma": f.ladder.gamma, "check": check,
            "gamma_sweep": list(f.gamma_sweep.gamma), "title": f.title or Path(path).stem, "path": str(path),
            "source": source}


def _build(problem):
    from .arm import VirtualArm

    try:
        arm = VirtualArm(**problem["arm"])
    except ArmocpError as exc:
        raise type(exc)(f"{problem['path']}: {exc}") from exc
    qs = {n: np.array([p["q"][j] for j in arm.joints]) for n, p in problem["positions"].items()}
    dq = np.array([problem["check"]["dq"].get(j, 0.0) for j in arm.joints])
    fk = arm.skeleton.frame_position("hand")
    for n, q in qs.items():
        p = np.asarray(fk(q)).ravel()[[0, 2]]
        stated = np.array(problem["positions"][n]["hand"])
        if np.linalg.norm(p - stated) > HAND_CHECK_M:
            raise ModelFileError(f"{problem['path']}: positions.{n}.hand_m = {stated.tolist()} m but q_deg puts "
                                 f"the hand at (x, z) = {p.round(4).tolist()} m (expected within {HAND_CHECK_M} m)")
    return arm, qs, dq


def solve_ladders(problem, check: bool = True, progress: bool = False) -> dict:
    """Solve the ladder at every position (and check each pattern by simulation).  Returns
    {"arm", "ladders": {name: posture_ladder dict + "checks"}, "timing": {...}, "status"}.

    Interrupted (:mod:`armocp.interrupts`) between positions or during a forward check, it
    returns what is complete -- whole positions, and the checks done at the one in progress --
    with ``status`` ``"interrupted"`` and ``message``, instead of raising."""
    from .ocp import hold_check, posture_ladder

    arm, qs, dq = _build(problem)
    ladders = {}
    status, message = "ok", ""
    t0 = time.perf_counter()
    try:
        for k, (n, q) in enumerate(qs.items()):
            interrupts.checkpoint(f"before position {n}")
            lad = posture_ladder(arm, q, fractions=problem["fractions"], gamma=problem["gamma"])
            lad["checks"] = []
            ladders[n] = lad
            if check:
                for j, sol in enumerate(lad["patterns"]):
                    interrupts.checkpoint(f"at position {n}, before the forward check of pattern {j}")
                    hc = hold_check(sol, dq=dq, t_end=problem["check"]["t_end"],
                                    tolerance=problem["check"]["tolerance"])
                    hc.pop("result")
                    lad["checks"].append(hc)
                    if progress:
                        print(f"posture {n} pattern {j}: lambda_min {sol.eig[0]:.3f} N m/rad, hand settles "
                              f"{1000 * hc['hand_error_m']:.3f} mm from the target", flush=True)
            if progress:
                spent = time.perf_counter() - t0
                left = spent / (k + 1) * (len(qs) - k - 1)
                print(f"position {n} done ({k + 1}/{len(qs)}, {spent:.0f} s; about {left:.0f} s left)", flush=True)
    except Interrupted as exc:
        status, message = "interrupted", str(exc)
    wall = time.perf_counter() - t0
    ipopt = sum(lad["time_s"] for lad in ladders.values())
    return {"arm": arm, "ladders": ladders, "status": status, "message": message,
            "timing": {"wall_s": wall, "ipopt_s": ipopt, "ipopt_calls": sum(lad["ipopt_calls"] for lad in ladders.values()),
                       "ipopt_iterations": sum(lad["ipopt_iterations"] for lad in ladders.values())}}


#: kind -> the reader that checks a file of that kind completely (``armocp check`` uses it)
LOADERS = {"simulation": read_simulation, "ladder": read_ladder}
#: the other kinds: their schema and reader live with what runs them, imported on demand (reading
#: a simulation file imports neither Dask nor the optimiser)
OTHER_KINDS = {"ocp": ("armocp.ocp.files", "read_ocp"), "sweep": ("armocp.sweep.spec", "plan"),
               "reflex": ("armocp.reflex_problem", "read_reflex"), "study": ("armocp.studies", "read_study")}


def reader(kind: str):
    """The function that reads and checks a problem file of ``kind`` completely."""
    if kind in LOADERS:
        return LOADERS[kind]
    module, name = OTHER_KINDS[kind]
    return getattr(importlib.import_module(module), name)


def register_all_kinds() -> None:
    """Import the schema of every problem kind (:data:`armocp.schema.KINDS`)."""
    for module, _ in OTHER_KINDS.values():
        importlib.import_module(module)
