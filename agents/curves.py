"""Learning curves of a pz-train run folder: ``curves.png`` from its ``log.csv``, with the no-recovery
and expert levels of ``validation.json`` (``agents.validation``) on the validation panels."""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path

logger = logging.getLogger(__name__)

PANELS = (("val_mean_speed_kmh", "validation mean speed km/h"), ("val_outflow_vph", "validation outflow veh/h"),
          ("mean_return", "mean training return (last 10 episodes)"), ("kl", "approximate KL per batch"),
          ("entropy_cav", "CAV entropy (nats per agent)"), ("entropy_tl", "light entropy (nats per agent)"),
          ("explained_variance", "critic explained variance"), ("control", "share of steps under control"))


def write_curves(run: Path) -> Path | None:
    """Plot each logged quantity of ``run/log.csv`` against frames into ``run/curves.png``; return its
    path, or None when matplotlib is not installed (it comes with the ``agents`` and ``leaderboard`` extras)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        logger.warning("matplotlib is not installed, so no curves.png: pip install -c requirements/lock.txt "
                       "'mixedautonomy[agents]' brings it")
        return None
    rows = list(csv.DictReader((run / "log.csv").open()))
    panels = [(key, title) for key, title in PANELS if rows and key in rows[0]]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.8), squeeze=False)
    frames = [int(r["frames"]) for r in rows]
    refs = json.loads((run / "validation.json").read_text()) if (run / "validation.json").is_file() else {}
    for ax, (key, title) in zip(axes[0], panels):
        values = [float(r[key]) if r[key] not in ("", "nan") else math.nan for r in rows]
        points = [(f, v) for f, v in zip(frames, values) if not math.isnan(v)]
        ax.plot([f for f, _ in points], [v for _, v in points], marker=".")
        for name, style in (("none", ":"), ("expert", "--")):
            if key in refs.get(name, {}):
                ax.axhline(refs[name][key], linestyle=style, color="grey", linewidth=1, label=name)
        if key.startswith("val_") and refs:
            ax.legend(fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("frames", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    path = run / "curves.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
