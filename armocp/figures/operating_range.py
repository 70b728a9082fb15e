"""Fig. 6 equivalent: the passive operating range of every fascicle over the range of motion."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io import write_text_atomic  # noqa: E402
from . import save_png  # noqa: E402


def operating_ranges(config: str = "va15", steps: int = 7) -> dict:
    """Passive steady-state Lce/Lce0 range {muscle: (min, max)} over a grid of ``steps`` angles
    per joint spanning the joint ranges."""
    from ..arm import VirtualArm

    arm = VirtualArm(config)
    sk = arm.skeleton
    grid = np.array(np.meshgrid(*[np.linspace(lo, hi, steps) for lo, hi in zip(sk.lower, sk.upper)]))
    lengths = np.array([arm.lmt(q) for q in grid.reshape(sk.nq, -1).T])
    out = {}
    for i, m in enumerate(arm.muscles):
        lce = [arm.muscle[m].steady_state(0.0, lmt)["Lce_norm"] for lmt in lengths[:, i]]
        out[m] = (float(min(lce)), float(max(lce)))
    return out


def draw(out_dir: Path, config: str = "va15") -> list[Path]:
    ranges = operating_ranges(config)
    muscles = list(ranges)[::-1]
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    ax.axvspan(0.45, 1.0, color="0.9", label="paper's band 0.45..1.0")
    for k, m in enumerate(muscles):
        lo, hi = ranges[m]
        ax.plot([lo, hi], [k, k], color="k", lw=6, solid_capstyle="butt")
    ax.set_yticks(range(len(muscles)), muscles)
    ax.set_xlabel("fascicle length Lce / Lce0 (passive steady state)")
    ax.set_xlim(0.2, 1.3)
    ax.set_title(f"Operating range over the range of motion ({config}), after Song et al. Fig. 6")
    ax.legend(loc="lower right", fontsize=8)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = write_text_atomic(out / "operating_range.csv",
                            "muscle,Lce_min_L0,Lce_max_L0\n" + "".join(f"{m},{lo:.4f},{hi:.4f}\n" for m, (lo, hi) in ranges.items()))
    return [save_png(fig, out / "operating_range.png"), csv]
