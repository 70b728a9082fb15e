"""Figures of the studies: hand paths with stiffness ellipses to scale, alpha patterns,
afferents, trade-off curves.  Each ``draw_*`` writes one PNG atomically and returns its path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..figures import save_png  # noqa: E402
from ..stiffness import stiffness_ellipse  # noqa: E402

CMAP = plt.get_cmap("viridis")


def _colour(i, n):
    return CMAP(0.85 * i / max(1, n - 1))


def _ellipse_xy(K, centre=(0.0, 0.0), scale=1.0):
    """(horizontal = z, vertical = x) points of K's ellipse around centre (x, z), times scale."""
    pts = stiffness_ellipse(np.asarray(K, float)).points(120, scale)
    return centre[1] + pts[:, 1], centre[0] + pts[:, 0]


def draw_stiffness_arrival(summary: dict, traces: dict, path: Path) -> Path:
    rows, d = summary["levels"], np.asarray(summary["direction"])
    ag, an = summary["agonists"], summary["antagonists"]
    n = len(rows)
    fig, ax = plt.subplots(2, 3, figsize=(16, 9.5), constrained_layout=True)
    tw_format = dict(useOffset=False)
    kmax = max(stiffness_ellipse(np.asarray(r["Kx_at_T_resimulated"])).major for r in rows)
    scale = 0.05 / kmax  # m per N/m: the stiffest axis 5 cm
    for i, r in enumerate(rows):
        key, c = f"k{r['fraction']:g}", _colour(i, n)
        hand, sim = traces[f"{key}_hand"], traces[f"{key}_hand_resimulated"]
        ax[0, 0].plot(100 * hand[:, 1], 100 * hand[:, 0], color=c, lw=1.5, label=f"k = {r['k_N_per_m']:.0f} N/m")
        ax[0, 0].plot(100 * sim[:, 1], 100 * sim[:, 0], color=c, lw=0.8, ls=":")
        z, x = _ellipse_xy(r["Kx_at_T_resimulated"], hand[-1], scale)
        ax[0, 0].plot(100 * z, 100 * x, color=c, lw=1)
        z, x = _ellipse_xy(r["Kx_at_T_resimulated"])
        ax[0, 2].plot(z, x, color=c, lw=1.4, label=f"k = {r['k_N_per_m']:.0f}: d'Kd = "
                      f"{r['stiffness_at_T_resimulated_N_per_m']:.0f} N/m")
        t = traces[f"{key}_t"]
        a = traces[f"{key}_alpha"]
        muscles = summary["muscles"]
        s_ag = a[:, [muscles.index(m) for m in ag]].sum(axis=1)
        s_an = a[:, [muscles.index(m) for m in an]].sum(axis=1)
        ax[1, 0].step(t[:-1], s_ag, where="post", color=c, lw=1.4)
        ax[1, 0].step(t[:-1], s_an, where="post", color=c, lw=1.0, ls="--")
        for j, (m, ls) in enumerate(((ag[0], "-"), (an[0], "--"))):
            ax[1, 1].plot(t, traces[f"{key}_{m}.Ia"], color=c, ls=ls, lw=1.1)
            ax[1, 2].plot(t, traces[f"{key}_{m}.II"], color=c, ls=ls, lw=1.1)
    p0 = np.asarray(summary["hand_start_m"])
    ax[0, 0].plot(100 * p0[1], 100 * p0[0], "ko", ms=4)
    ax[0, 0].set(xlabel="hand z, lateral (cm)", ylabel="hand x, anterior (cm)",
                 title=f"hand paths (dotted: re-simulated), ellipses at T\n(to scale: 1 cm = {0.01 / scale:.0f} N/m)")
    ax[0, 0].axis("equal")
    ax[0, 0].legend(fontsize=8)
    ks = [r["k_N_per_m"] for r in rows]
    ax[0, 1].plot(ks, [r["effort_s"] for r in rows], "o-", color="C0", label="effort (integral of sum alpha^2, s)")
    ax[0, 1].set(xlabel="stiffness floor at T along the movement, k (N/m)", ylabel="effort (s)",
                 title=f"effort against the floor (capacity {summary['capacity_N_per_m']:.0f} N/m)")
    tw = ax[0, 1].twinx()
    over_mm = [1e3 * r["overshoot_m"] for r in rows]
    tw.plot(ks, over_mm, "s--", color="C3", label="overshoot past B along d (mm)")
    tw.set_ylabel("overshoot past B along d (mm; < 0: short of B)", color="C3")
    tw.ticklabel_format(axis="y", **tw_format)
    mid = 0.5 * (max(over_mm) + min(over_mm))   # at least +-0.5 mm shown: equal overshoots read as equal
    half = max(0.5, 0.6 * (max(over_mm) - min(over_mm)))
    tw.set_ylim(mid - half, mid + half)
    ax[0, 1].legend(loc="upper left", fontsize=8)
    lim = 1.1 * kmax
    ax[0, 2].plot([0, lim * d[1]], [0, lim * d[0]], "k-", lw=0.6)
    ax[0, 2].set(xlabel="F_z per m (N/m)", ylabel="F_x per m (N/m)", title="ellipses at T (re-simulated state)\nline: movement direction")
    ax[0, 2].axis("equal")
    ax[0, 2].legend(fontsize=7)
    ax[1, 0].set(xlabel="t (s)", ylabel="summed alpha", title=f"drives: agonists {'+'.join(ag)} (solid),\n"
                 f"antagonists {'+'.join(an)} (dashed)")
    ax[1, 1].set(xlabel="t (s)", ylabel="Ia (pulses/s)", title=f"Ia (re-simulated): {ag[0]} (solid), {an[0]} (dashed)")
    ax[1, 2].set(xlabel="t (s)", ylabel="II (pulses/s)", title=f"II (re-simulated): {ag[0]} (solid), {an[0]} (dashed)")
    fig.suptitle(summary.get("title") or "stiffness at arrival")
    return save_png(fig, path)


def draw_static_ellipses(summary: dict, arm, path: Path) -> Path:
    rows, muscles = summary["patterns"], summary["muscles"]
    fig, ax = plt.subplots(1, 3, figsize=(16, 5.2), constrained_layout=True)
    colours = {None: "0.3", "x": plt.get_cmap("Blues"), "z": plt.get_cmap("Oranges")}
    kmax = max(r["major_N_per_m"] for r in rows)
    scale = 0.05 / kmax
    hand = np.asarray(summary["hand_m"])
    levels = sorted({r["k_N_per_m"] for r in rows if r["direction"]})

    def colour(r):
        if r["direction"] is None:
            return "0.3"
        return colours[r["direction"]](0.4 + 0.5 * levels.index(r["k_N_per_m"]) / max(1, len(levels) - 1))

    width = 0.8 / len(rows)
    for i, r in enumerate(rows):
        c = colour(r)
        K = np.asarray(r["Kx_finite_differences_N_per_m"])
        z, x = _ellipse_xy(K, hand, scale)
        ax[0].plot(100 * z, 100 * x, color=c, lw=1.3, label=f"{r['name']}: {r['major_axis_deg_from_x']:+.0f} deg")
        z, x = _ellipse_xy(K)
        ax[1].plot(z, x, color=c, lw=1.3)
        ax[2].bar(np.arange(len(muscles)) + (i - len(rows) / 2 + 0.5) * width, r["alpha"], width, color=c,
                  label=r["name"])
    ax[0].plot(0, 0, "ks", ms=5)
    ax[0].plot([0, 100 * hand[1]], [0, 100 * hand[0]], "k-", lw=0.6)
    ax[0].plot(100 * hand[1], 100 * hand[0], "ko", ms=3)
    ax[0].set(xlabel="z, lateral (cm)", ylabel="x, anterior (cm)",
              title=f"at the hand, to scale (1 cm = {0.01 / scale:.0f} N/m)")
    ax[0].axis("equal")
    ax[0].legend(fontsize=7, title="major axis from x")
    ax[1].set(xlabel="F_z per m (N/m)", ylabel="F_x per m (N/m)",
              title="K_x (finite differences); blue: along x, orange: z")
    ax[1].axis("equal")
    ax[2].set_xticks(range(len(muscles)), muscles)
    ax[2].set(ylabel="alpha", title="least-effort patterns")
    ax[2].legend(fontsize=7, ncol=2)
    fig.suptitle(summary.get("title") or "static co-contraction and the stiffness ellipse")
    return save_png(fig, path)


def draw_hold_floor(summary: dict, traces: dict, path: Path) -> Path:
    rows = summary["levels"]
    n = len(rows)
    fig, ax = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    for i, r in enumerate(rows):
        key, c = f"k{r['fraction']:g}", _colour(i, n)
        t, q = traces[f"{key}_t"], traces[f"{key}_q"]
        q0 = np.radians(summary["q_deg"])
        ax[0, 0].plot(t, np.degrees(q[:, 0] - q0[0]), color=c, lw=1.4, label=f"k = {r['k_Nm_per_rad']:.2f} N m/rad")
        ax[0, 0].plot(t, np.degrees(q[:, 1] - q0[1]), color=c, lw=1.0, ls="--")
        ax[1, 0].step(t[:-1], traces[f"{key}_alpha"].sum(axis=1), where="post", color=c, lw=1.3)
        ax[1, 0].axhline(traces[f"{key}_alpha_static"].sum(), color=c, lw=0.6, ls=":")
        ax[1, 1].plot(t, traces[f"{key}_lambda_min_resimulated"], color=c, lw=1.3)
        ax[1, 1].axhline(r["k_Nm_per_rad"], color=c, lw=0.6, ls=":")
    ks = [r["k_Nm_per_rad"] for r in rows]
    ax[0, 1].plot(ks, [r["effort_s"] for r in rows], "o-", label="effort (integral of sum alpha^2)")
    ax[0, 1].plot(ks, [r["static_pattern_effort_s"] for r in rows], "s:", label="the static pattern held for T")
    ax[0, 1].plot(ks, [r["corrective_drive_s"] for r in rows], "^--", label="corrective drive (beyond the pattern)")
    tw = ax[0, 1].twinx()
    tw.plot(ks, [r["rms_deviation_deg"] for r in rows], "d-", color="C3", label="RMS deviation (deg)")
    tw.set_ylabel("RMS deviation from the posture (deg)", color="C3")
    ax[0, 1].set(xlabel="floor on lambda_min(K_q), k (N m/rad)", ylabel="s",
                 title=f"the trade-off (capacity {summary['capacity_Nm_per_rad']:.2f} N m/rad)")
    ax[0, 1].legend(fontsize=8, loc="upper left")
    ax[0, 0].set(xlabel="t (s)", ylabel="q - q_posture (deg)", title="shoulder (solid), elbow (dashed)")
    ax[0, 0].legend(fontsize=8)
    ax[1, 0].set(xlabel="t (s)", ylabel="summed alpha", title="drive (dotted: the static pattern of the floor)")
    ax[1, 1].set(xlabel="t (s)", ylabel="lambda_min(K_q) (N m/rad)",
                 title="smallest joint stiffness, re-simulated (dotted: the floor)")
    fig.suptitle(summary.get("title") or "holding with a stiffness floor")
    return save_png(fig, path)
