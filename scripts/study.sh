#!/usr/bin/env bash
# The multi-seed study of docs/results.md (issue 26): does CDE explore and learn better than
# DrQ-v2? Microwave, ground-truth masks, the paper's sparse reward, batch 64 (the paper's is 256),
# 3e4 agent steps, evaluations every 5000 frames on fresh episodes plus a final one of 50, the
# seed phase's intrinsic reward paid (Algorithm 1 read literally), every run from one binary.
#
#   scripts/study.sh BIN RUNS_DIR DEADLINE [JOBS]
#
#   BIN       a copied xtask binary of one build (e.g. ~/cde-bin/xtask-HASH); every run of the
#             study must use the same one, which the runs' config.toml and this log record
#   RUNS_DIR  where the run directories go: RUNS_DIR/study__microwave__METHOD__gt__SEED
#   DEADLINE  when to stop, as `date -d` reads it (e.g. "02:10" or "2026-12-24 02:10"): each
#             invocation gets --max-wall-s up to it, stops at an episode end with a checkpoint,
#             and the next call of this script resumes it
#   JOBS      runs at a time (default 2: this project's machines have 2 cores)
#
# Runs go in the order rgb 0, cde 0, rgb 1, cde 1, rgb 2, cde 2; a finished run (its eval.csv
# ends with the final evaluation) is skipped, an unfinished one resumed. Logs: RUNS_DIR/*.log.
set -euo pipefail
bin="$(readlink -f "${1:?usage: scripts/study.sh BIN RUNS_DIR DEADLINE [JOBS]}")"
runs="${2:?RUNS_DIR}"
deadline="$(date -d "${3:?DEADLINE}" +%s)"
jobs="${4:-2}"
mkdir -p "$runs"
[ -x "$bin" ] || { echo "study: $bin is not an executable xtask binary" >&2; exit 1; }
if [ "$deadline" -le "$(date +%s)" ]; then
  echo "study: the deadline $(date -d "@$deadline") has passed; give a date too (e.g. \"2026-12-24 02:10\" or \"tomorrow 02:10\")" >&2
  exit 1
fi

STEPS=30000
COMMON=(--task microwave --masks gt --batch-size 64 --frames "$STEPS" run.eval_every_frames=5000
        agent.intrinsic_before_first_update=paid)
MIN_WALL_S=600 # not worth starting a run for less than one checkpointed episode's worth

finished() { # the last row of eval.csv is the final evaluation
  local csv="$1/eval.csv"
  [ -f "$csv" ] && awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "final") col = i }
                            END { exit !(col && $col == 1) }' "$csv"
}

one() {
  local method="$1" seed="$2" dir="$runs/study__microwave__${1}__gt__${2}"
  if finished "$dir"; then
    echo "study: $dir is finished"
    return 0
  fi
  local wall=$((deadline - $(date +%s)))
  if [ "$wall" -lt "$MIN_WALL_S" ]; then
    echo "study: $dir not started, $wall s left before the deadline"
    return 0
  fi
  local args
  if [ -f "$dir/config.toml" ]; then
    args=(train --resume "$dir" --max-wall-s "$wall")
  else
    args=(train "${COMMON[@]}" --method "$method" --seed "$seed" --run-dir "$dir" --max-wall-s "$wall")
  fi
  echo "study: $(date -Is) $bin ${args[*]}" | tee -a "$runs/study.log"
  nice -n 19 "$bin" "${args[@]}" >>"$dir.log" 2>&1 || echo "study: $dir exited with $? (see $dir.log)" | tee -a "$runs/study.log"
}
export -f one finished
export bin runs deadline MIN_WALL_S STEPS
export COMMON_STR="${COMMON[*]}"

printf '%s\n' "rgb 0" "cde 0" "rgb 1" "cde 1" "rgb 2" "cde 2" |
  xargs -P "$jobs" -L 1 bash -c 'COMMON=($COMMON_STR); one "$0" "$1"'
