#!/usr/bin/env python3
"""The tables of docs/results.md, from run directories' train.csv / eval.csv (standard library only).

    python3 scripts/results_tables.py episodes RUN_DIR [--every 3]
    python3 scripts/results_tables.py thirds RUN_DIR [RUN_DIR ...] [--frames N]
    python3 scripts/results_tables.py random-vs-trained RUN_DIR [--seed-frames 2000]
    python3 scripts/results_tables.py eval RUN_DIR

`thirds` splits frames 0..N (default: the shortest run's last logged frame, so that every run is
cut at the same frame) into three equal windows and aggregates the per-episode exploration
measures of the episodes ending in each: the paper's early / middle / late stages.
"""

import argparse
import csv
import math
import os
import sys


def read(run_dir, name):
    path = os.path.join(run_dir, name)
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _num(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def col(row, name):
    return row.get(name, float("nan"))


def mean(values):
    values = [v for v in values if not math.isnan(v)]
    return sum(values) / len(values) if values else float("nan")


def fmt(value, digits=2):
    return "-" if math.isnan(value) else f"{value:.{digits}f}"


def label(run_dir):
    return os.path.basename(os.path.normpath(run_dir))


def episodes(args):
    rows = read(args.run_dir, "train.csv")
    has_int = any(col(r, "episode_intrinsic_reward") > 0 for r in rows)
    has_sat = any(not math.isnan(col(r, "episode_action_saturated_fraction")) for r in rows)
    head = ["frame", "return (env)"] + (["r_int"] if has_int else []) + [
        "visible", "closest (m)", "mean dist (m)", "best progress", "success"]
    if has_sat:
        head += ["saturated", "mean abs a"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    picked = [r for i, r in enumerate(rows) if i < 3 or i % args.every == 0 or i == len(rows) - 1]
    for r in picked:
        cells = [f"{col(r, 'frame'):.0f}", fmt(col(r, "episode_reward"))]
        if has_int:
            cells.append(fmt(col(r, "episode_intrinsic_reward"), 1))
        cells += [fmt(col(r, "episode_visible_fraction")), fmt(col(r, "episode_min_distance_m"), 3),
                  fmt(col(r, "episode_mean_distance_m"), 3), fmt(col(r, "episode_best_progress")),
                  f"{col(r, 'episode_success'):.0f}"]
        if has_sat:
            cells += [fmt(col(r, "episode_action_saturated_fraction")), fmt(col(r, "episode_mean_abs_action"))]
        print("| " + " | ".join(cells) + " |")


def thirds(args):
    runs = {d: read(d, "train.csv") for d in args.run_dirs}
    end = args.frames or min(max(col(r, "frame") for r in rows) for rows in runs.values() if rows)
    edges = [0, end / 3, 2 * end / 3, end]
    print(f"Windows of frames 0-{end:.0f} (episodes ending in each):\n")
    print("| run | stage (frames) | episodes | visible fraction (mean) | closest (m, min) | "
          "mean distance (m, mean) | best progress (max) | successful episodes | saturated (mean) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run_dir, rows in runs.items():
        for k in range(3):
            lo, hi = edges[k], edges[k + 1]
            window = [r for r in rows if lo < col(r, "frame") <= hi]
            if not window:
                continue
            visible = mean([col(r, "episode_visible_fraction") for r in window])
            closest = min(col(r, "episode_min_distance_m") for r in window)
            distance = mean([col(r, "episode_mean_distance_m") for r in window])
            progress = max(col(r, "episode_best_progress") for r in window)
            successes = sum(1 for r in window if col(r, "episode_success") > 0)
            saturated = mean([col(r, "episode_action_saturated_fraction") for r in window])
            print(f"| {label(run_dir)} | {lo:.0f}-{hi:.0f} | {len(window)} | {fmt(visible)} | {fmt(closest, 3)} | "
                  f"{fmt(distance, 3)} | {fmt(progress)} | {successes} | {fmt(saturated)} |")


def random_vs_trained(args):
    rows = read(args.run_dir, "train.csv")
    end = max(col(r, "frame") for r in rows)
    groups = [(f"random (seed frames 0-{args.seed_frames})", [r for r in rows if col(r, "frame") <= args.seed_frames]),
              (f"trained, last third (frames {2 * end / 3:.0f}-{end:.0f})",
               [r for r in rows if col(r, "frame") > 2 * end / 3])]
    print("| policy | episodes | return (mean) | closest (m, mean) | mean distance (m, mean) | "
          "best progress (mean / max) | visible (mean) | success |")
    print("|---|---|---|---|---|---|---|---|")
    for name, group in groups:
        if not group:
            continue
        progress = [col(r, "episode_best_progress") for r in group]
        print(f"| {name} | {len(group)} | {fmt(mean([col(r, 'episode_reward') for r in group]))} | "
              f"{fmt(mean([col(r, 'episode_min_distance_m') for r in group]), 3)} | "
              f"{fmt(mean([col(r, 'episode_mean_distance_m') for r in group]), 3)} | "
              f"{fmt(mean(progress), 3)} / {fmt(max(progress), 3)} | "
              f"{fmt(mean([col(r, 'episode_visible_fraction') for r in group]))} | "
              f"{sum(1 for r in group if col(r, 'episode_success') > 0)} |")


def evaluations(args):
    rows = read(args.run_dir, "eval.csv")
    parts = [f"frame {col(r, 'frame'):.0f}: return {fmt(col(r, 'episode_reward'), 1)}, success "
             f"{fmt(col(r, 'success_rate'))}" for r in rows]
    print("; ".join(parts) + ".")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("episodes")
    p.add_argument("run_dir")
    p.add_argument("--every", type=int, default=3, help="every Nth episode (and the first three and the last)")
    p.set_defaults(run=episodes)
    p = sub.add_parser("thirds")
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--frames", type=float, default=None, help="cut every run at this frame")
    p.set_defaults(run=thirds)
    p = sub.add_parser("random-vs-trained")
    p.add_argument("run_dir")
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run=random_vs_trained)
    p = sub.add_parser("eval")
    p.add_argument("run_dir")
    p.set_defaults(run=evaluations)
    args = parser.parse_args()
    for d in getattr(args, "run_dirs", [getattr(args, "run_dir", None)]):
        if d and not os.path.exists(os.path.join(d, "train.csv")):
            sys.exit(f"error: {d} has no train.csv; is it a run directory (made by `cargo xtask train`)?")
    args.run(args)


if __name__ == "__main__":
    main()
