#!/usr/bin/env python3
"""The tables of docs/results.md, from runs' train.csv / eval.csv (standard library only).

A RUN is a run directory (holding train.csv / eval.csv, as `xtask train` writes it) or the
prefix of a run's committed copies, e.g. docs/results/paper__microwave__rgb__gt__0 for
docs/results/paper__microwave__rgb__gt__0.train.csv and .eval.csv. Every command prints markdown.

    python3 scripts/results_tables.py runs [--manifest CSV]            # the runs, builds, commands
    python3 scripts/results_tables.py episodes RUN [RUN ...] [--every 3] # per-episode measures
    python3 scripts/results_tables.py thirds RUN [RUN ...] [--frames N]  # early / middle / late
    python3 scripts/results_tables.py random-vs-trained RUN [RUN ...] [--seed-frames 2000]
    python3 scripts/results_tables.py eval RUN                           # one run's evaluations
    python3 scripts/results_tables.py eval-table RUN [RUN ...]           # success per evaluation
    python3 scripts/results_tables.py successes RUN [RUN ...] [--graze 23] [--held 100]
    python3 scripts/results_tables.py seed-phase RUN [--seed-frames 2000]
    python3 scripts/results_tables.py timing RUN [RUN ...] [--seed-frames 2000]
    python3 scripts/results_tables.py saturation RUN [RUN ...] [--seed-frames 2000]
    python3 scripts/results_tables.py vertices [--csv docs/results/pinning/replay_vertices.csv]
    python3 scripts/results_tables.py diag LABEL=RUN [LABEL=RUN ...] [--seed-frames 2000]
    python3 scripts/results_tables.py probes [--dir docs/results/pinning]
    python3 scripts/results_tables.py formulas
    python3 scripts/results_tables.py page [docs/results.md] [--check]  # refill the page's tables

`thirds` splits frames 0..N (default: the shortest run's last logged frame, so that every run is
cut at the same frame) into three equal windows and aggregates the per-episode exploration
measures of the episodes ending in each: the paper's early / middle / late stages.
"""

import argparse
import contextlib
import csv
import io
import math
import os
import shlex
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(os.path.dirname(HERE), "docs", "results")


# ---------------------------------------------------------------------------------------------
# Reading


def csv_path(run, log):
    """train.csv / eval.csv of a run directory, or RUN.train.csv / RUN.eval.csv beside it."""
    inside = os.path.join(run, f"{log}.csv")
    if os.path.isdir(run) and os.path.exists(inside):
        return inside
    return f"{os.path.normpath(run)}.{log}.csv"


def read_csv(path):
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]


def read(run, log):
    return read_csv(csv_path(run, log))


def _num(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def col(row, name):
    value = row.get(name, float("nan"))
    return float("nan") if value is None else value


def mean(values):
    values = [v for v in values if not math.isnan(v)]
    return sum(values) / len(values) if values else float("nan")


def median(values):
    values = [v for v in values if not math.isnan(v)]
    return statistics.median(values) if values else float("nan")


def fmt(value, digits=2):
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def label(run):
    return os.path.basename(os.path.normpath(run))


def table(head, rows):
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(str(c) for c in cells) + " |")


def updating(rows, seed_frames):
    """Episodes that began after the seed frames (every step of them with updates)."""
    return [r for r in rows if col(r, "frame") - col(r, "episode_length") >= seed_frames]


def seed_phase(rows, seed_frames):
    """Episodes that ended within the seed frames (every action uniform random)."""
    return [r for r in rows if col(r, "frame") <= seed_frames]


# ---------------------------------------------------------------------------------------------
# Commands


def runs(args):
    with open(args.manifest, newline="") as f:
        manifest = list(csv.DictReader(f))
    rows = []
    for m in manifest:
        run = os.path.join(RESULTS, m["run"])
        train, evals = read(run, "train"), read(run, "eval")
        last = evals[-1] if evals else {}
        rows.append([f"`{m['run']}`", m["build"], m["look"], f"{len(train)}",
                     f"{col(train[-1], 'frame'):.0f}" if train else "-",
                     f"{sum(1 for r in train if col(r, 'episode_success') > 0)}",
                     f"{len(evals)}", f"{fmt(col(last, 'success_rate'))} at {col(last, 'frame'):.0f}"
                     if evals else "-"])
    table(["run", "build", "look", "episodes", "last frame", "training successes", "evaluations",
           "last evaluation's success"], rows)
    print()
    for m in manifest:
        print(f"- `{m['run']}` (build {m['build']}): `{m['command']}`")


def episodes(args):
    for run in args.runs:
        rows = read(run, "train")
        if len(args.runs) > 1:
            print(f"\n### {label(run)}\n")
        has_int = any(col(r, "episode_intrinsic_reward") > 0 for r in rows)
        has_sat = any(not math.isnan(col(r, "episode_action_saturated_fraction")) for r in rows)
        head = ["frame", "return (env)"] + (["r_int"] if has_int else []) + [
            "visible", "closest (m)", "mean dist (m)", "best progress", "success"]
        if has_sat:
            head += ["saturated", "mean abs a"]
        picked = [r for i, r in enumerate(rows) if i < 3 or i % args.every == 0 or i == len(rows) - 1]
        out = []
        for r in picked:
            cells = [f"{col(r, 'frame'):.0f}", fmt(col(r, "episode_reward"))]
            if has_int:
                cells.append(fmt(col(r, "episode_intrinsic_reward"), 1))
            cells += [fmt(col(r, "episode_visible_fraction")), fmt(col(r, "episode_min_distance_m"), 3),
                      fmt(col(r, "episode_mean_distance_m"), 3), fmt(col(r, "episode_best_progress")),
                      f"{col(r, 'episode_success'):.0f}"]
            if has_sat:
                cells += [fmt(col(r, "episode_action_saturated_fraction")), fmt(col(r, "episode_mean_abs_action"))]
            out.append(cells)
        table(head, out)


def thirds(args):
    data = {run: read(run, "train") for run in args.runs}
    end = args.frames or min(max(col(r, "frame") for r in rows) for rows in data.values() if rows)
    edges = [0, end / 3, 2 * end / 3, end]
    print(f"Windows of frames 0-{end:.0f} (episodes ending in each):\n")
    out = []
    for run, rows in data.items():
        for k in range(3):
            lo, hi = edges[k], edges[k + 1]
            window = [r for r in rows if lo < col(r, "frame") <= hi]
            if not window:
                continue
            out.append([label(run), f"{lo:.0f}-{hi:.0f}", len(window),
                        fmt(mean([col(r, "episode_visible_fraction") for r in window])),
                        fmt(min(col(r, "episode_min_distance_m") for r in window), 3),
                        fmt(mean([col(r, "episode_mean_distance_m") for r in window]), 3),
                        fmt(max(col(r, "episode_best_progress") for r in window)),
                        sum(1 for r in window if col(r, "episode_success") > 0),
                        fmt(mean([col(r, "episode_action_saturated_fraction") for r in window]))])
    table(["run", "stage (frames)", "episodes", "visible fraction (mean)", "closest (m, min)",
           "mean distance (m, mean)", "best progress (max)", "successful episodes", "saturated (mean)"], out)


def random_vs_trained(args):
    out = []
    for run in args.runs:
        rows = read(run, "train")
        end = max(col(r, "frame") for r in rows)
        groups = [(f"random (seed frames 0-{args.seed_frames:.0f})", seed_phase(rows, args.seed_frames)),
                  (f"trained, last third (frames {2 * end / 3:.0f}-{end:.0f})",
                   [r for r in rows if col(r, "frame") > 2 * end / 3])]
        for name, group in groups:
            if not group:
                continue
            progress = [col(r, "episode_best_progress") for r in group]
            out.append([label(run), name, len(group), fmt(mean([col(r, "episode_reward") for r in group])),
                        fmt(mean([col(r, "episode_min_distance_m") for r in group]), 3),
                        fmt(mean([col(r, "episode_mean_distance_m") for r in group]), 3),
                        f"{fmt(mean(progress), 3)} / {fmt(max(progress), 3)}",
                        fmt(mean([col(r, "episode_visible_fraction") for r in group])),
                        sum(1 for r in group if col(r, "episode_success") > 0)])
    table(["run", "policy", "episodes", "return (mean)", "closest (m, mean)", "mean distance (m, mean)",
           "best progress (mean / max)", "visible (mean)", "successful episodes"], out)


def _eval_cell(r):
    """success (and success at end, where logged) of one evaluation row."""
    cell = fmt(col(r, "success_rate"))
    if not math.isnan(col(r, "success_at_end_rate")):
        cell += f" / {fmt(col(r, 'success_at_end_rate'))}"
    return cell


def evaluations(args):
    rows = read(args.run, "eval")
    parts = [f"frame {col(r, 'frame'):.0f}{' (final)' if col(r, 'final') == 1 else ''}: return "
             f"{fmt(col(r, 'episode_reward'), 1)}, success {_eval_cell(r)}" for r in rows]
    print("; ".join(parts) + ".")


def eval_table(args):
    data = {run: read(run, "eval") for run in args.runs}
    frames = sorted({col(r, "frame") for rows in data.values() for r in rows if col(r, "final") != 1})
    has_final = any(col(r, "final") == 1 for rows in data.values() for r in rows)
    head = ["run", "episodes per evaluation"] + [f"{f:.0f}" for f in frames] + (["final"] if has_final else [])
    out = []
    for run, rows in data.items():
        by_frame = {col(r, "frame"): r for r in rows if col(r, "final") != 1}
        final = [r for r in rows if col(r, "final") == 1]
        n = {f"{col(r, 'episodes'):.0f}" for r in rows if not math.isnan(col(r, "episodes"))}
        cells = [label(run), "/".join(sorted(n)) if n else "(not logged)"]
        for f in frames:
            r = by_frame.get(f)
            cells.append("-" if r is None else _eval_cell(r) + (f" (return {fmt(col(r, 'episode_reward'), 1)})"
                                                              if col(r, "success_rate") > 0 else ""))
        if has_final:
            cells.append(_eval_cell(final[0]) if final else "-")
        out.append(cells)
    table(head, out)
    print("\nEach cell: success_rate (an episode succeeded at some step)" +
          (", / success_at_end_rate where logged" if any(
              not math.isnan(col(r, "success_at_end_rate")) for rows in data.values() for r in rows) else "") +
          "; the return (mean over the evaluation's episodes) where the success is above 0.")


def successes(args):
    out, summary = [], []
    for run in args.runs:
        rows = read(run, "train")
        end = max([col(r, "frame") for r in rows] + [col(r, "frame") for r in read(run, "eval")])
        hits = [r for r in rows if col(r, "episode_success") > 0]
        for r in hits:
            ret = col(r, "episode_reward")
            kind = "graze" if ret <= args.graze else ("held" if ret >= args.held else "between")
            out.append([label(run), f"{col(r, 'frame'):.0f}", fmt(ret, 0), kind])
        grazes = sum(1 for r in hits if col(r, "episode_reward") <= args.graze)
        held = [r for r in hits if col(r, "episode_reward") >= args.held]
        first_held = col(held[0], "frame") if held else float("nan")
        summary.append([label(run), len(hits), f"{col(hits[0], 'frame'):.0f}" if hits else "-", grazes,
                        len(held), f"{first_held:.0f}" if held else "-",
                        f"{(end - first_held) / args.update_every:.0f}" if held else "-"])
    table(["run", "frame (episode end)", "return = steps in the success band", "kind"], out)
    print()
    table(["run", "successful training episodes", "first (frame)", f"grazes (return <= {args.graze})",
           f"held (return >= {args.held})", "first held (frame)",
           f"updates after the first held episode's end (1 per {args.update_every:.0f} steps) to the run's last frame"], summary)


def seed_phase_cmd(args):
    rows = read(args.run, "train")
    seed = seed_phase(rows, args.seed_frames)
    later = [r for r in rows if col(r, "frame") > args.seed_frames]
    per_step = lambda r: col(r, "episode_intrinsic_reward") / col(r, "episode_length")
    total = sum(col(r, "episode_intrinsic_reward") for r in rows)
    seed_total = sum(col(r, "episode_intrinsic_reward") for r in seed)
    paid = 0.5 * math.log(2)
    out = [[f"seed phase (episodes ending by frame {args.seed_frames:.0f})", len(seed),
            fmt(mean([per_step(r) for r in seed]), 4), fmt(median([per_step(r) for r in seed]), 4),
            fmt(min(per_step(r) for r in seed), 4), fmt(max(per_step(r) for r in seed), 4),
            fmt(seed_total, 1), f"{100 * seed_total / total:.1f} %"]]
    end = max(col(r, "frame") for r in rows)
    edges = [args.seed_frames, end / 3, 2 * end / 3, end]
    for k in range(3):
        window = [r for r in later if edges[k] < col(r, "frame") <= edges[k + 1]]
        if window:
            s = sum(col(r, "episode_intrinsic_reward") for r in window)
            out.append([f"frames {edges[k]:.0f}-{edges[k + 1]:.0f}", len(window),
                        fmt(mean([per_step(r) for r in window]), 4), fmt(median([per_step(r) for r in window]), 4),
                        fmt(min(per_step(r) for r in window), 4), fmt(max(per_step(r) for r in window), 4),
                        fmt(s, 1), f"{100 * s / total:.1f} %"])
    print(f"{label(args.run)}: r_int per step (an episode's episode_intrinsic_reward / its length); "
          f"0.5 ln 2 = {paid:.4f}.\n")
    table(["episodes", "n", "per step (mean)", "per step (median)", "min", "max", "sum", "share of the run's sum"], out)
    above = [r for r in later if per_step(r) >= paid]
    print(f"\nLater episodes paying at least 0.5 ln 2 per step: {len(above)} of {len(later)}"
          + (" (frames " + ", ".join(f"{col(r, 'frame'):.0f}" for r in above) + ")" if above else "") + ".")


TIMING = ["act", "sample", "update", "env", "masks", "intrinsic", "store_and_log", "eval"]


def timing(args):
    out = []
    for run in args.runs:
        rows = updating(read(run, "train"), args.seed_frames)
        cells = [label(run), len(rows)]
        for name in TIMING:
            values = [col(r, f"timing/{name}_s") for r in rows]
            cells.append(f"{fmt(median(values))} ({fmt(min(values))}-{fmt(max(values))})")
        fps = [col(r, "fps") for r in rows]
        cells.append(f"{fmt(median(fps))} ({fmt(min(fps))}-{fmt(max(fps))})")
        wall = [col(r, "episode_length") / col(r, "fps") for r in rows]
        cells.append(f"{fmt(median(wall), 1)} ({fmt(min(wall), 1)}-{fmt(max(wall), 1)})")
        out.append(cells)
    table(["run", "episodes"] + [f"{n} (s)" for n in TIMING] + ["fps (steps/s)", "episode (s) = length / fps"], out)
    print(f"\nWall seconds per episode, median (min-max) over every episode that began after frame "
          f"{args.seed_frames:.0f}; `fps` is the episode's steps per wall second.")


def saturation(args):
    out = []
    for run in args.runs:
        rows = read(run, "train")
        if all(math.isnan(col(r, "episode_action_saturated_fraction")) for r in rows):
            out.append([label(run), len(rows), "(not logged by its build)", "-", "-"])
            continue
        seed, later = seed_phase(rows, args.seed_frames), [r for r in rows if col(r, "frame") > args.seed_frames]
        out.append([label(run), len(rows),
                    f"{fmt(mean([col(r, 'episode_action_saturated_fraction') for r in seed]), 3)} / "
                    f"{fmt(mean([col(r, 'episode_mean_abs_action') for r in seed]))}",
                    len(later), fmt(mean([col(r, "episode_action_saturated_fraction") for r in later]))])
    table(["run", "episodes", "random (seed frames): at the bound / mean abs a", "updating episodes",
           "updating: at the bound (mean)"], out)


def vertices(args):
    with open(args.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for m in rows:
        train = read(os.path.join(RESULTS, m["run"]), "train")
        out.append([m["run"], m["episodes"], f"{len(train)}", m["random_at_bound_mean_abs"],
                    m["updating_at_bound"], f"{m['vertex_pinned']} of {m['updating']}", m["vertices"]])
    table(["run", "episodes replayed (indices)", "episodes in the committed train.csv",
           "random: at the bound / mean abs a", "updating: at the bound (mean)",
           "updating episodes driven to one vertex", "vertices (sign of x y z grip)"], out)
    print(f"\nTranscribed from {rows[0]['source']}; the replays are not committed, so only the "
          "episode counts (and, with `saturation`, the at-the-bound means of the runs whose "
          "train.csv logs them) can be checked here.")


def diag(args):
    out = []
    for item in args.runs:
        name, _, run = item.partition("=")
        for r in [r for r in read(run, "train") if col(r, "frame") > args.seed_frames]:
            out.append([name, f"{col(r, 'frame'):.0f}", f"{(col(r, 'frame') - args.seed_frames) / 2:.0f}",
                        fmt(col(r, "actor_mean_saturated"), 3), fmt(col(r, "actor_mean_abs")),
                        fmt(col(r, "episode_action_saturated_fraction")),
                        fmt(col(r, "episode_mean_distance_m"), 3), fmt(col(r, "episode_visible_fraction"))])
    table(["run", "frame", "updates (1 per 2 steps after the seed frames)", "actor_mean_saturated",
           "actor_mean_abs", "episode's actions at the bound", "mean distance to the handle (m)",
           "handle visible"], out)


PROBES = [("sparse Microwave (all rewards 0)", "CDE-rs", 0, "rust_seed0.csv"),
          ("", "CDE-rs", 1, "rust_seed1.csv"), ("", "CDE-rs", 2, "rust_seed2.csv"),
          ("", "PyTorch", 0, "torch_seed0.csv"), ("", "PyTorch", 1, "torch_seed1.csv"),
          ("", "PyTorch", 2, "torch_seed2.csv"),
          ("dense Knob (rewards 0-0.065 per step)", "CDE-rs", 0, "rust_knob_seed0.csv"),
          ("", "PyTorch", 0, "torch_knob_seed0.csv"), ("", "PyTorch", 1, "torch_knob_seed1.csv"),
          ("", "PyTorch (continued)", 0, "torch_knob_long_seed0.csv")]


def probes(args):
    out = []
    for data, impl, seed, name in PROBES:
        rows = read_csv(os.path.join(args.dir, name))
        by = {int(col(r, "update")): r for r in rows}
        first = next((int(col(r, "update")) for r in rows if col(r, "actor_mean_saturated") > 0), None)
        at = lambda u, c: fmt(col(by[u], c)) if u in by else "-"
        out.append([data, impl, seed, f"`{name}`", max(by), first if first is not None else "none",
                    f"{at(100, 'actor_mean_saturated')} / {at(200, 'actor_mean_saturated')}",
                    f"{at(50, 'actor_mean_abs')} / {at(200, 'actor_mean_abs')}"])
    table(["data", "implementation", "seed", "csv", "updates", "first logged update with a component at the bound",
           "at the bound after 100 / 200 updates", "mean abs tanh(mu) after 50 / 200"], out)
    long = read_csv(os.path.join(args.dir, "torch_knob_long_seed0.csv"))
    print("\n`torch_knob_long_seed0.csv`, at the bound every 100 updates: " + ", ".join(
        f"{col(r, 'update'):.0f}: {fmt(col(r, 'actor_mean_saturated'))}" for r in long if col(r, "update") % 100 == 0) + ".")
    zero = [read_csv(os.path.join(args.dir, n)) for _, _, _, n in PROBES[:6]]
    losses = [col(r, "critic_loss") for rows in zero for r in rows if col(r, "update") >= 100]
    q200 = [col(r, "critic_q1") for rows in zero for r in rows if col(r, "update") == 200]
    dq = [col(r, "dq_da_abs") for rows in zero for r in rows if not math.isnan(col(r, "dq_da_abs"))]
    print(f"Zero-reward probes: critic loss {min(losses):.1e}-{max(losses):.1e} from update 100 on; "
          f"critic_q1 at update 200 {min(q200):.3f} to {max(q200):.3f}; "
          f"mean per-sample |dQ/da| (PyTorch, where logged) {mean(dq):.4f}.")


def formulas(_args):
    d = lambda x: 1 - math.tanh(x)
    out = [["kitchen reaching term 1 - tanh(2 d) at d = 0.20 m", f"{d(0.4):.3f}"],
           ["kitchen reaching term 1 - tanh(2 d) at d = 0.50 m", f"{d(1.0):.3f}"],
           ["robosuite's 1 - tanh(10 d) at d = 0.48 m", f"{d(4.8):.1e}"],
           ["robosuite's 1 - tanh(10 d) at d = 0.22 m", f"{d(2.2):.3f}"],
           ["Knob: 0.25 (1 - tanh(2 x 0.381)) per step (the last third's mean distance)", f"{0.25 * d(0.762):.4f}"],
           ["  the same over a 280-step episode", f"{280 * 0.25 * d(0.762):.1f}"],
           ["CDE's seed-phase r_int: gamma ln 2 = 0.5 ln 2 per step", f"{0.5 * math.log(2):.4f}"],
           ["  the same over a 280-step episode", f"{280 * 0.5 * math.log(2):.2f}"],
           ["  over the 2000 seed steps", f"{2000 * 0.5 * math.log(2):.1f}"],
           ["exploration std linear(1.0, 0.1, 100000) at steps 2000 / 20000 / 30000",
            " / ".join(f"{1 - 0.9 * s / 100000:.3f}" for s in (2000, 20000, 30000))],
           ["a freely falling body's extra drop per 0.05 s step, g dt^2", f"{9.81 * 0.05 ** 2:.4f} m"]]
    table(["quantity", "value"], out)


BEGIN = "<!-- results_tables:"
END = "<!-- /results_tables -->"


def page(args):
    """Refill every generated block of a markdown page in place (or, with --check, say if stale).

    A block is `<!-- results_tables: ARGS -->` ... `<!-- /results_tables -->`; its body becomes
    a line naming the command and that command's output, run from the repository's root."""
    root = os.path.dirname(HERE)
    with open(args.page) as f:
        lines = f.read().split("\n")
    out, i, blocks = [], 0, 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        i += 1
        if not line.startswith(BEGIN):
            continue
        command = line[len(BEGIN):].rsplit("-->", 1)[0].strip()
        while i < len(lines) and lines[i] != END:
            i += 1
        if i == len(lines):
            sys.exit(f"error: {args.page}: the block `{command}` has no {END}")
        buffer = io.StringIO()
        cwd = os.getcwd()
        try:
            os.chdir(root)
            with contextlib.redirect_stdout(buffer):
                run(shlex.split(command))
        finally:
            os.chdir(cwd)
        out += ["", f"`python3 scripts/results_tables.py {command}`:", "", buffer.getvalue().strip("\n"), ""]
        blocks += 1
    text = "\n".join(out)
    with open(args.page) as f:
        old = f.read()
    if args.check:
        if text != old:
            sys.exit(f"{args.page}: generated blocks are stale; run `python3 scripts/results_tables.py page {args.page}`")
        print(f"{args.page}: {blocks} generated blocks up to date")
    elif text != old:
        with open(args.page, "w") as f:
            f.write(text)
        print(f"{args.page}: {blocks} generated blocks refilled", file=sys.stderr)


def main():
    run(sys.argv[1:])


def run(argv):
    parser = argparse.ArgumentParser(prog="results_tables.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    def runs_arg(p, many=True):
        if many:
            p.add_argument("runs", nargs="+", help="run directories or docs/results/NAME prefixes")
        else:
            p.add_argument("run", help="a run directory or a docs/results/NAME prefix")

    p = sub.add_parser("runs", help="the committed runs: build, look, size, command")
    p.add_argument("--manifest", default=os.path.join(RESULTS, "history_runs.csv"))
    p.set_defaults(run_fn=runs)
    p = sub.add_parser("episodes", help="per-episode measures")
    runs_arg(p)
    p.add_argument("--every", type=int, default=3, help="every Nth episode (and the first three and the last)")
    p.set_defaults(run_fn=episodes)
    p = sub.add_parser("thirds", help="exploration measures over thirds of training")
    runs_arg(p)
    p.add_argument("--frames", type=float, default=None, help="cut every run at this frame")
    p.set_defaults(run_fn=thirds)
    p = sub.add_parser("random-vs-trained", help="seed-frame episodes against the last third")
    runs_arg(p)
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run_fn=random_vs_trained)
    p = sub.add_parser("eval", help="one run's evaluations, as a sentence")
    runs_arg(p, many=False)
    p.set_defaults(run_fn=evaluations)
    p = sub.add_parser("eval-table", help="success per evaluation frame, one row per run")
    runs_arg(p)
    p.set_defaults(run_fn=eval_table)
    p = sub.add_parser("successes", help="every successful training episode, grazes against held")
    runs_arg(p)
    p.add_argument("--graze", type=float, default=23, help="a return at most this is a graze")
    p.add_argument("--held", type=float, default=100, help="a return at least this held the success")
    p.add_argument("--update-every", type=float, default=2)
    p.set_defaults(run_fn=successes)
    p = sub.add_parser("seed-phase", help="the intrinsic reward of the seed phase against later")
    runs_arg(p, many=False)
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run_fn=seed_phase_cmd)
    p = sub.add_parser("timing", help="where an episode's wall time went (timing/*_s)")
    runs_arg(p)
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run_fn=timing)
    p = sub.add_parser("saturation", help="actions at the bound, where train.csv logs them")
    runs_arg(p)
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run_fn=saturation)
    p = sub.add_parser("vertices", help="the replays' vertex pinning (transcribed) beside the CSVs' episodes")
    p.add_argument("--csv", default=os.path.join(RESULTS, "pinning", "replay_vertices.csv"))
    p.set_defaults(run_fn=vertices)
    p = sub.add_parser("diag", help="actor_mean_saturated per updating episode")
    p.add_argument("runs", nargs="+", help="LABEL=RUN")
    p.add_argument("--seed-frames", type=float, default=2000)
    p.set_defaults(run_fn=diag)
    p = sub.add_parser("probes", help="the pinning probes' CSVs")
    p.add_argument("--dir", default=os.path.join(RESULTS, "pinning"))
    p.set_defaults(run_fn=probes)
    p = sub.add_parser("formulas", help="the numbers on the page computed from formulas")
    p.set_defaults(run_fn=formulas)

    p = sub.add_parser("page", help="refill the generated blocks of a markdown page (docs/results.md)")
    p.add_argument("page", nargs="?", default=os.path.join(os.path.dirname(HERE), "docs", "results.md"))
    p.add_argument("--check", action="store_true", help="exit 1 if a block is stale instead of writing")
    p.set_defaults(run_fn=page)

    args = parser.parse_args(argv)
    for item in getattr(args, "runs", []) + ([args.run] if isinstance(getattr(args, "run", None), str) else []):
        path = item.partition("=")[2] if args.command == "diag" else item
        if not os.path.exists(csv_path(path, "train")):
            sys.exit(f"error: {path} has no train.csv (nor {os.path.normpath(path)}.train.csv); is it a run "
                     "directory (made by `cargo xtask train`) or a docs/results/NAME prefix?")
    args.run_fn(args)


if __name__ == "__main__":
    main()
