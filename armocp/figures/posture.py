"""The stiffness-ladder experiments of Song et al. (2008) Figs 8-9: problem file, run, figures.

``run_ladder(problem, out_dir)`` reads a ladder problem file (``problems/stiffness_ladder.toml``),
solves the 18 posture problems with :func:`armocp.ocp.posture_ladder`, checks every pattern
by forward simulation from a perturbed state (:func:`armocp.ocp.hold_check`) and writes,
each atomically into ``out_dir``:

- ``ladder.json`` (every pattern: status, iterations, time, residuals, alpha, Lce, forces,
  K_q, K_x, Ia, II, the forward check; settings and units) and ``ladder.csv`` (one row per pattern),
- ``fig8.png`` / ``fig8.csv``: (a) the arm and the hand at A, B, C seen from above; (b) the
  steady-state Ia, II (left axis) and Lce (right axis) of the six muscles at A, B, C,
- ``fig9.png`` / ``fig9.csv``: Ia and II against gamma_stat = gamma_dyn at A, B, C,
- ``ellipses.png`` / ``ellipses.csv``: end-point stiffness ellipses of the ladder at each position.

No physics here: the numbers come from :mod:`armocp.ocp` and :mod:`armocp.stiffness`.
Degrees appear only in the problem file (``_deg`` keys) and on the plots.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..errors import ArmocpError, ModelFileError  # noqa: E402
from ..io import atomic_path, write_text_atomic  # noqa: E402
from ..problems import _get, problem_path  # noqa: E402
from ..resources import load_toml  # noqa: E402

#: the hand position stated in the file must match the joint angles to this (m)
HAND_CHECK_M = 1e-3


def read_ladder(path) -> dict:
    """Read and validate a ladder problem file; angles converted to rad.  Returns a dict with
    ``arm`` (VirtualArm kwargs), ``positions`` {name: {"q": rad list, "hand": (x, z) m}},
    ``fractions``, ``gamma``, ``check`` {"dq": rad list, "t_end": s, "tolerance": m},
    ``gamma_sweep`` (list), ``title``, ``path``."""
    path = problem_path(path)
    data = load_toml(path)
    where = str(path)
    model = _get(data, "model", where, dict)
    arm = {"config": _get(model, "config", f"{where} [model]", str)}
    smooth = _get(model, "smooth", f"{where} [model]", default=True)
    if not (smooth is True or (isinstance(smooth, (int, float)) and not isinstance(smooth, bool) and smooth > 0)):
        raise ModelFileError(f"{where} [model]: field 'smooth' must be true or a positive sharpness, got {smooth!r} "
                             "(the optimiser needs the smooth muscle)")
    arm["smooth"] = smooth
    if "path_file" in model:
        arm["path_file"] = _get(model, "path_file", f"{where} [model]", str)
    positions_t = _get(data, "positions", where, dict)
    if not positions_t:
        raise ModelFileError(f"{where}: [positions] names no position")
    positions = {}
    for name, tab in positions_t.items():
        w = f"{where} [positions.{name}]"
        if not isinstance(tab, dict):
            raise ModelFileError(f"{w}: expected a table with q_deg and hand_m, got {tab!r}")
        qd = _get(tab, "q_deg", w, dict)
        q = {j: math.radians(_get(qd, j, f"{w} q_deg", float)) for j in qd}
        hand_t = _get(tab, "hand_m", w, dict)
        hand = (_get(hand_t, "x", f"{w} hand_m", float), _get(hand_t, "z", f"{w} hand_m", float))
        positions[name] = {"q": q, "hand": hand}
    lad = _get(data, "ladder", where, dict)
    fr = _get(lad, "fractions", f"{where} [ladder]", list)
    fractions = [_get({"f": f}, "f", f"{where} [ladder] fractions", float) for f in fr]
    if not fractions or any(f <= 0 for f in fractions) or any(b <= a for a, b in zip(fractions, fractions[1:])):
        raise ModelFileError(f"{where} [ladder]: fractions {fr!r} must be positive and increasing")
    gamma = _get(lad, "gamma", f"{where} [ladder]", float)
    chk = _get(data, "check", where, dict, default={})
    dq_deg = _get(chk, "perturbation_deg", f"{where} [check]", dict, default={})
    check = {"dq": {j: math.radians(_get(dq_deg, j, f"{where} [check] perturbation_deg", float)) for j in dq_deg},
             "t_end": _get(chk, "t_end", f"{where} [check]", float, 8.0),
             "tolerance": _get(chk, "tolerance_m", f"{where} [check]", float, 1e-3)}
    sweep_t = _get(data, "gamma_sweep", where, dict, default={"gamma": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]})
    sweep = [_get({"g": g}, "g", f"{where} [gamma_sweep] gamma", float)
             for g in _get(sweep_t, "gamma", f"{where} [gamma_sweep]", list)]
    return {"arm": arm, "positions": positions, "fractions": fractions, "gamma": gamma, "check": check,
            "gamma_sweep": sweep, "title": str(data.get("title", path.stem)), "path": str(path)}


def _build(problem):
    from ..arm import VirtualArm

    try:
        arm = VirtualArm(**problem["arm"])
        qs = {n: arm._joint_vector(p["q"]) for n, p in problem["positions"].items()}
        dq = arm._joint_vector({j: problem["check"]["dq"].get(j, 0.0) + 0.5 * (lo + hi)
                                for j, lo, hi in zip(arm.joints, arm.skeleton.lower, arm.skeleton.upper)})
        dq = dq - 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    except ArmocpError as exc:
        raise type(exc)(f"{problem['path']}: {exc}") from exc
    fk = arm.skeleton.frame_position("hand")
    for n, q in qs.items():
        p = np.asarray(fk(q)).ravel()[[0, 2]]
        stated = np.array(problem["positions"][n]["hand"])
        if np.linalg.norm(p - stated) > HAND_CHECK_M:
            raise ModelFileError(f"{problem['path']} [positions.{n}]: hand_m = {stated.tolist()} m but q_deg puts "
                                 f"the hand at (x, z) = {p.round(4).tolist()} m (expected within {HAND_CHECK_M} m)")
    return arm, qs, dq


def solve_ladders(problem, check: bool = True, progress: bool = False) -> dict:
    """Solve the ladder at every position (and check each pattern by simulation).  Returns
    {"arm", "ladders": {name: posture_ladder dict + "checks"}, "timing": {...}}."""
    from ..ocp import hold_check, posture_ladder

    arm, qs, dq = _build(problem)
    ladders = {}
    t0 = time.perf_counter()
    for n, q in qs.items():
        lad = posture_ladder(arm, q, fractions=problem["fractions"], gamma=problem["gamma"])
        lad["checks"] = []
        if check:
            for j, sol in enumerate(lad["patterns"]):
                hc = hold_check(sol, dq=dq, t_end=problem["check"]["t_end"], tolerance=problem["check"]["tolerance"])
                hc.pop("result")
                lad["checks"].append(hc)
                if progress:
                    print(f"posture {n} pattern {j}: lambda_min {sol.eig[0]:.3f} N m/rad, hand settles "
                          f"{1000 * hc['hand_error_m']:.3f} mm from the target")
        ladders[n] = lad
    wall = time.perf_counter() - t0
    ipopt = sum(lad["time_s"] for lad in ladders.values())
    return {"arm": arm, "ladders": ladders, "timing": {"wall_s": wall, "ipopt_s": ipopt}}


# ---------------------------------------------------------------------------------- writing
def _save_png(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _save_csv(path: Path, header, rows) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in r])
    return write_text_atomic(path, buf.getvalue())


def _afferents(sol, gamma):
    """Settled Ia, II (pulses/s) of every muscle at the equilibrium for gamma, read from
    the arm's output function at the settled state."""
    y = sol.arm.outputs(sol.state(gamma), sol.inputs(gamma))
    return (np.array([y[f"{m}.Ia"] for m in sol.muscles]), np.array([y[f"{m}.II"] for m in sol.muscles]))


def fig8_data(ladders) -> dict:
    """Base pattern at each position: Lce (L0), Ia, II (pulses/s) per muscle."""
    out = {}
    for n, lad in ladders.items():
        s = lad["patterns"][0]
        Ia, II = _afferents(s, s.gamma)
        out[n] = {"lce": s.lce, "Ia": Ia, "II": II, "hand": s.hand, "q": s.q}
    return out


def fig9_data(ladders, gammas) -> dict:
    """Ia, II (pulses/s) per muscle against gamma at each position (base pattern)."""
    out = {}
    for n, lad in ladders.items():
        s = lad["patterns"][0]
        rows = [_afferents(s, g) for g in gammas]
        out[n] = {"gamma": np.array(gammas), "Ia": np.array([r[0] for r in rows]), "II": np.array([r[1] for r in rows])}
    return out


def draw_fig8(arm, data, out: Path, title="") -> list[Path]:
    muscles = arm.muscles
    names = list(data)
    fig = plt.figure(figsize=(15, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 4)
    ax = fig.add_subplot(gs[:, 0])
    sk = arm.skeleton
    for n in names:
        q = data[n]["q"]
        pts = np.array([np.asarray(sk.frame_position(f)(q)).ravel() for f in ("shoulder", "elbow", "hand")])
        ax.plot(100 * pts[:, 2], 100 * pts[:, 0], "-o", color="0.5", ms=3)
        ax.plot(100 * data[n]["hand"][1], 100 * data[n]["hand"][0], "ks", ms=7)
        ax.annotate(n, (100 * data[n]["hand"][1], 100 * data[n]["hand"][0]), xytext=(6, 4), textcoords="offset points")
    ax.set_xlabel("hand z, lateral (cm)")
    ax.set_ylabel("hand x, anterior (cm)")
    ax.set_title("(a) hand positions, seen from above")
    ax.axis("equal")
    x = np.arange(len(names))
    for i, m in enumerate(muscles):
        a = fig.add_subplot(gs[i // 3, 1 + i % 3])
        a.plot(x, [data[n]["Ia"][i] for n in names], "r-o", label="Ia")
        a.plot(x, [data[n]["II"][i] for n in names], "r--s", label="II")
        a.set_ylabel("firing (pulses/s)", color="r")
        a.set_xticks(x, names)
        b = a.twinx()
        b.plot(x, [data[n]["lce"][i] for n in names], "k-^", label="Lce")
        b.set_ylabel("Lce / Lce0", color="k")
        a.set_title(f"(b) {m}")
        if i == 0:
            a.legend(loc="upper left", fontsize=8)
            b.legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "Fig. 8: steady-state Ia, II and Lce at A, B, C (gamma = 0.3)")
    png = _save_png(fig, out / "fig8.png")
    rows = [[n, m, float(data[n]["hand"][0]), float(data[n]["hand"][1]), float(data[n]["lce"][i]),
             float(data[n]["Ia"][i]), float(data[n]["II"][i])] for n in names for i, m in enumerate(muscles)]
    c = _save_csv(out / "fig8.csv", ["position", "muscle", "hand_x_m", "hand_z_m", "lce_norm", "Ia_pps", "II_pps"], rows)
    return [png, c]


def draw_fig9(arm, data, out: Path) -> list[Path]:
    muscles = arm.muscles
    names = list(data)
    fig, axes = plt.subplots(2, len(muscles), figsize=(18, 6.5), constrained_layout=True, sharex=True)
    styles = ["-o", "-s", "-^", "-v", "-d"]
    for i, m in enumerate(muscles):
        for k, n in enumerate(names):
            d = data[n]
            axes[0, i].plot(d["gamma"], d["Ia"][:, i], styles[k % 5], label=n)
            axes[1, i].plot(d["gamma"], d["II"][:, i], styles[k % 5], label=n)
        axes[0, i].set_title(m)
        axes[1, i].set_xlabel("gamma_stat = gamma_dyn (-)")
    axes[0, 0].set_ylabel("Ia (pulses/s)")
    axes[1, 0].set_ylabel("II (pulses/s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Fig. 9: equilibrium Ia and II against fusimotor drive at A, B, C")
    png = _save_png(fig, out / "fig9.png")
    rows = [[n, float(g), m, float(data[n]["Ia"][k, i]), float(data[n]["II"][k, i])]
            for n in names for k, g in enumerate(data[n]["gamma"]) for i, m in enumerate(muscles)]
    c = _save_csv(out / "fig9.csv", ["position", "gamma", "muscle", "Ia_pps", "II_pps"], rows)
    return [png, c]


def draw_ellipses(arm, ladders, out: Path) -> list[Path]:
    from ..stiffness import stiffness_ellipse

    fig, axes = plt.subplots(1, len(ladders) + 1, figsize=(5 * (len(ladders) + 1), 5), constrained_layout=True)
    rows = []
    cmap = plt.get_cmap("viridis")
    kmax = max(stiffness_ellipse(s.endpoint_stiffness).major for lad in ladders.values() for s in lad["patterns"])
    scale = 0.05 / kmax  # m per N/m: the stiffest axis drawn 5 cm long
    for n, lad in ladders.items():
        pats = lad["patterns"]
        for j, s in enumerate(pats):
            e = stiffness_ellipse(s.endpoint_stiffness)
            pts = e.points(120, scale)
            col = cmap(j / max(1, len(pats) - 1))
            axes[0].plot(100 * (s.hand[1] + pts[:, 1]), 100 * (s.hand[0] + pts[:, 0]), color=col, lw=1)
            rows.append([n, j, float(s.k_floor), float(s.eig[0]), float(s.eig[1]), float(e.major), float(e.minor),
                         math.degrees(e.angle), float(e.area), *np.asarray(s.endpoint_stiffness).ravel().tolist()])
        axes[0].annotate(n, (100 * pats[0].hand[1], 100 * pats[0].hand[0]), xytext=(8, 8), textcoords="offset points")
    axes[0].set_xlabel("hand z, lateral (cm)")
    axes[0].set_ylabel("hand x, anterior (cm)")
    axes[0].axis("equal")
    axes[0].set_title(f"end-point stiffness ellipses (1 cm = {0.01 / scale:.0f} N/m)")
    for k, (n, lad) in enumerate(ladders.items()):
        ax = axes[k + 1]
        pats = lad["patterns"]
        for j, s in enumerate(pats):
            e = stiffness_ellipse(s.endpoint_stiffness)
            pts = e.points(120)
            ax.plot(pts[:, 1], pts[:, 0], color=cmap(j / max(1, len(pats) - 1)), lw=1.2,
                    label=f"{j}: lambda_min(K_q) = {s.eig[0]:.2f} N m/rad")
        ax.set_title(f"position {n}: K_x per unit displacement")
        ax.set_xlabel("F_z per m (N/m)")
        ax.set_ylabel("F_x per m (N/m)")
        ax.axis("equal")
        ax.legend(fontsize=7)
    png = _save_png(fig, out / "ellipses.png")
    c = _save_csv(out / "ellipses.csv", ["position", "pattern", "k_floor_Nm_per_rad", "Kq_eig_min", "Kq_eig_max",
                                         "Kx_major_N_per_m", "Kx_minor_N_per_m", "Kx_angle_deg", "Kx_area",
                                         "Kx_xx", "Kx_xz", "Kx_zx", "Kx_zz"], rows)
    return [png, c]


def write_ladders(problem, solved, out: Path) -> list[Path]:
    arm = solved["arm"]
    muscles = arm.muscles
    out.mkdir(parents=True, exist_ok=True)
    rep = {"title": problem["title"], "problem": problem["path"], "muscles": muscles, "joints": arm.joints,
           "gamma": problem["gamma"], "fractions": problem["fractions"], "timing": solved["timing"],
           "units": {"q": "rad", "hand": "m", "alpha": "1", "lce": "L0", "force": "N", "K_q": "N m/rad",
                     "K_x": "N/m", "Ia": "pulses/s", "II": "pulses/s", "time": "s"},
           "positions": {}}
    rows = []
    for n, lad in solved["ladders"].items():
        pats = []
        for j, s in enumerate(lad["patterns"]):
            d = s.summary()
            chk = lad["checks"][j] if lad["checks"] else None
            d["hold_check"] = chk
            pats.append(d)
            rows.append([n, j, float(lad["levels"][j]), s.status, s.iterations, float(s.time_s), float(s.eig[0]),
                         float(s.eig[1]), float(s.residual["force_N"]), float(s.residual["torque_Nm"]),
                         float("nan") if chk is None else float(chk["hand_error_m"]),
                         *s.alpha.tolist(), *s.lce.tolist(), *s.force.tolist(), *s.Ia.tolist(), *s.II.tolist()])
        rep["positions"][n] = {"capacity_Nm_per_rad": lad["capacity"], "levels_Nm_per_rad": lad["levels"],
                               "ipopt_time_s": lad["time_s"], "patterns": pats}
    js = write_text_atomic(out / "ladder.json", json.dumps(rep, indent=2, default=float))
    header = ["position", "pattern", "level_Nm_per_rad", "status", "iterations", "time_s", "Kq_eig_min", "Kq_eig_max",
              "force_residual_N", "torque_residual_Nm", "hold_error_m"]
    for k in ("alpha", "lce_norm", "force_N", "Ia_pps", "II_pps"):
        header += [f"{k}.{m}" for m in muscles]
    c = _save_csv(out / "ladder.csv", header, rows)
    return [js, c]


def run_ladder(path, out_dir, progress: bool = False, check: bool = True) -> list[Path]:
    """Run a ladder problem file and write data and figures into ``out_dir``; returns the paths.
    A pattern whose forward check misses the tolerance is reported (``hold_ok`` false in
    ladder.json and a SolverError after writing everything)."""
    from ..errors import SolverError

    problem = read_ladder(path)
    solved = solve_ladders(problem, check=check, progress=progress)
    out = Path(out_dir)
    paths = write_ladders(problem, solved, out)
    arm, ladders = solved["arm"], solved["ladders"]
    paths += draw_fig8(arm, fig8_data(ladders), out)
    paths += draw_fig9(arm, fig9_data(ladders, problem["gamma_sweep"]), out)
    paths += draw_ellipses(arm, ladders, out)
    bad = [(n, j, c["hand_error_m"]) for n, lad in ladders.items() for j, c in enumerate(lad["checks"])
           if c["hand_error_m"] > problem["check"]["tolerance"]]
    if bad:
        raise SolverError(f"forward check: patterns {[(n, j) for n, j, _ in bad]} settle "
                          f"{[round(1000 * e, 3) for *_, e in bad]} mm from their targets (tolerance "
                          f"{1000 * problem['check']['tolerance']} mm); results written to {out}")
    return paths


def draw(out_dir, **_) -> list[Path]:
    """The figure family ``posture``: runs the shipped ladder problem (Figs 8, 9, ellipses)."""
    return run_ladder("stiffness_ladder.toml", out_dir)
