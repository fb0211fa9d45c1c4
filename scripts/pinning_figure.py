#!/usr/bin/env python3
"""Draws the corner-pinning probes (CSV files of `pinning_probe` and `drqv2_torch_probe.py`) as one
figure: the fraction of the actor's mean components at the bound and their mean size, against the
update, one line per probe (CDE-rs solid, PyTorch dashed).

    python scripts/pinning_figure.py OUT.png TITLE LABEL=FILE.csv [LABEL=FILE.csv ...]

A label starting with "torch" is drawn dashed; labels ending in the same digit (the seed) share a colour. Needs matplotlib.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main():
    out, title, probes = sys.argv[1], sys.argv[2], [arg.split("=", 1) for arg in sys.argv[3:]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
    for label, path in probes:
        rows = list(csv.DictReader(open(path)))
        update = [int(r["update"]) for r in rows]
        style = "--" if label.startswith("torch") else "-"
        color = f"C{label[-1]}" if label[-1].isdigit() else None  # one colour per seed
        for ax, column in zip(axes, ("actor_mean_saturated", "actor_mean_abs")):
            ax.plot(update, [float(r[column]) for r in rows], style, color=color, label=label)
    axes[0].set_ylabel("fraction of tanh(mu) components at |.| >= 0.99")
    axes[1].set_ylabel("mean |tanh(mu)|")
    for ax in axes:
        ax.set_xlabel("update (batch 64)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
