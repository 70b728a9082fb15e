"""The arm with its musculotendon paths at a few postures, seen from above (thorax frame).

The view looks down the thorax y axis (superior): lateral (z) to the right, anterior (x) up.
Bones are drawn as grey lines between joint centres; each muscle as its path polyline
(origin, via points, wrap tangent points and arcs, insertion).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import save_png

DEG = math.pi / 180
POSTURES = (  # (shoulder, elbow, forearm) in deg
    (0.0, 0.0, 0.0),
    (0.0, 90.0, 0.0),
    (60.0, 60.0, 60.0),
    (110.0, 125.0, -80.0),
)


def draw(out_dir: Path, config: str = "va15") -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..paths import MusclePaths

    paths = MusclePaths.load(config)
    sk = paths.skeleton
    cmap = plt.get_cmap("tab20")
    colours = {m: cmap(k % 20) for k, m in enumerate(paths.muscles)}
    fig, axes = plt.subplots(2, 2, figsize=(12.5, 11))
    axes = axes.ravel()
    for ax, posture in zip(axes, POSTURES):
        q = np.array(posture[: sk.nq]) * DEG
        chain = [np.array(sk.frame_position(f)(q)).ravel() for f in ("clavicle", "scapula", "humerus", "ulna", "radius", "hand")]
        chain = np.array(chain)
        ax.plot(chain[:, 2] * 100, chain[:, 0] * 100, "-o", color="0.55", lw=5, ms=5, alpha=0.6, zorder=1)
        for m, pts in paths.points(q).items():
            ax.plot(pts[:, 2] * 100, pts[:, 0] * 100, "-", color=colours[m], lw=1.4, label=m, zorder=2)
            ax.plot(pts[[0, -1], 2] * 100, pts[[0, -1], 0] * 100, "o", color=colours[m], ms=3, zorder=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("lateral z (cm)")
        ax.set_ylabel("anterior x (cm)")
        ax.set_title("shoulder %.0f°, elbow %.0f°, forearm %.0f°" % posture[:3] if sk.nq == 3 else "shoulder %.0f°, elbow %.0f°" % posture[:2])
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=9, title="muscle")
    fig.suptitle(f"Musculotendon paths ({config}), seen from above (thorax frame; grey: clavicle-scapula-GH-elbow-radial head-hand)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.92, 0.96))
    target = Path(out_dir) / "paths.png"
    return [save_png(fig, target, dpi=100)]
