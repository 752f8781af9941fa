"""Learning curves of a pz-train run folder: ``curves.png`` from its ``log.csv``."""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

logger = logging.getLogger(__name__)

PANELS = (("mean_return", "mean training return (last 10 episodes)"), ("kl", "approximate KL per batch"),
          ("entropy_cav", "CAV entropy (nats per agent)"), ("entropy_tl", "light entropy (nats per agent)"),
          ("explained_variance", "critic explained variance"), ("control", "share of steps under control"))


def write_curves(run: Path) -> Path | None:
    """Plot each logged quantity of ``run/log.csv`` against frames into ``run/curves.png``; return its
    path, or None when matplotlib is not installed (it comes with the ``leaderboard`` extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        logger.info("matplotlib is not installed: no curves.png")
        return None
    rows = list(csv.DictReader((run / "log.csv").open()))
    panels = [(key, title) for key, title in PANELS if rows and key in rows[0]]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.8), squeeze=False)
    frames = [int(r["frames"]) for r in rows]
    for ax, (key, title) in zip(axes[0], panels):
        values = [float(r[key]) if r[key] not in ("", "nan") else math.nan for r in rows]
        ax.plot(frames, values, marker=".")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("frames", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    path = run / "curves.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
