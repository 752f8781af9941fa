"""The study's plots (matplotlib, Agg): per-family bars with 95% intervals and learning curves from each
training run's ``log.csv``."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

from agents.study.claims import LABELS

if TYPE_CHECKING:
    from agents.study.report import Report


PLOT_METRICS = ("crashes", "mean_speed_kmh", "outflow_vph", "ttr_s", "co2_g_per_km", "speed_cv")
COLOURS = {"ppo-attn": "#1f77b4", "ppo": "#ff7f0e", "none": "#7f7f7f", "expert": "#2ca02c"}


def write_plots(rep: Report) -> list[Path]:
    """Per-family bars with 95% intervals and learning curves per seen variant (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = rep.out / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    p = rep.plan
    for fam in p.plan_families:
        variants = p.family_variants(fam)
        fig, axes = plt.subplots(2, 3, figsize=(13, 7))
        width = 0.8 / max(1, len(rep.systems))
        for ax, m in zip(axes.flat, PLOT_METRICS):
            for i, s in enumerate(rep.systems):
                stats_ = [rep.mean(s, v, m) for v in variants]
                means = [x[0] for x in stats_]
                halves = [x[1] if math.isfinite(x[1]) else 0.0 for x in stats_]
                xs = [j + (i - (len(rep.systems) - 1) / 2) * width for j in range(len(variants))]
                ax.bar(xs, [x if math.isfinite(x) else 0.0 for x in means], width, yerr=halves, capsize=3,
                       label=s, color=COLOURS.get(s))
            if not any(math.isfinite(rep.mean(s, v, m)[0]) for s in rep.systems for v in variants):
                ax.text(0.5, 0.5, "no defined values", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks(range(len(variants)))
            ax.set_xticklabels(variants, rotation=20, fontsize=8)
            ax.set_title(LABELS.get(m, m), fontsize=10)
        if rep.systems:
            axes.flat[0].legend(fontsize=8)
        fig.suptitle(f"{fam}: means over {len(p.eval_seeds)} evaluation seeds, 95% intervals")
        written.append(_save_figure(plt, fig, folder / f"family_{fam}.png"))
    for v in p.seen:
        fig, ax = plt.subplots(figsize=(6, 4))
        drawn = 0
        for algo in p.algos:
            for seed in p.train_seeds:
                xs, ys = learning_curve(rep.out / "runs" / f"{algo}__{v}__s{seed}" / "log.csv")
                if len(xs):
                    ax.plot(xs, ys, marker="." if len(xs) < 20 else None, label=f"{algo} seed {seed}",
                            color=COLOURS.get(algo))
                    drawn += 1
        if not drawn:
            ax.text(0.5, 0.5, "no finished training episodes logged\n(log.csv: frames, mean_return)",
                    ha="center", va="center", transform=ax.transAxes)
        else:
            ax.legend(fontsize=8)
        ax.set_xlabel("frames")
        ax.set_ylabel("mean return (last 10 episodes)")
        ax.set_title(f"learning curves: {v}")
        written.append(_save_figure(plt, fig, folder / f"learning_{v}.png"))
    return written


def _save_figure(plt, fig, path: Path) -> Path:
    """Lay out, write (PNG, 90 dpi) and close ``fig``; return ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def learning_curve(path: Path) -> tuple[list[float], list[float]]:
    """(frames, mean_return) from a run's log.csv, finite values only; empty when absent."""
    if not path.is_file():
        return [], []
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or "frames" not in reader.fieldnames or "mean_return" not in reader.fieldnames:
                return [], []
            xs, ys = [], []
            for row in reader:
                try:
                    x, y = float(row["frames"]), float(row["mean_return"])
                except (TypeError, ValueError):
                    continue
                if math.isfinite(x) and math.isfinite(y):
                    xs.append(x)
                    ys.append(y)
            return xs, ys
    except (OSError, csv.Error):
        return [], []
