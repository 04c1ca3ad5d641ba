#!/usr/bin/env bash
# A grid of runs (envs x methods x presets x seeds), each cell made, run and resumed
# by launch/run.sh; the logic is target/release/experiment's.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/experiment.sh --envs E1,E2 --algos A1,A2 [--presets P1,P2] --seeds 1,2,3 --out DIR
                            [--generations G] [--sims N] [--parallel J] [--shard I/N]
                            [--set KEY=VALUE]... [--no-record] [--dry-run]

--envs, --algos, --presets, --seeds   the grid: every combination is a cell, a run
                  directory DIR/runs/ENV-ALGO-PRESET-sSEED (presets default: paper)
--generations G   each cell's generation limit (default 1000; it stops at the goal);
                  the same grid again with a larger G takes on every cell that spent
                  its budget, from its last checkpoint
--parallel J      cells at once (default 1); each gets cores / J sims (at least 1)
--sims N          sims per cell instead
--shard I/N       only every N-th cell, starting at cell I (I from 0 to N-1): N
                  machines share one grid; with a Slurm array --array=0-$((N-1)),
                  pass --shard "$SLURM_ARRAY_TASK_ID/N"
--set KEY=VALUE   a config field of every cell (repeatable), as launch/run.sh's; a
                  method's own section ([rl] [ddpg] [es] [lc]) goes to its cells only
--no-record       cells do not write recording.mcap
--dry-run         list the cells and their state (to do, running, stopped at
                  generation g, reached the goal, budget spent); run nothing

Cells are numbered seed by seed, then env, method and preset (the last changes
fastest), in that fixed order whatever order the lists are given in. Run the same
command again to go on: finished cells are skipped and stopped ones resumed, so a
crash, a reboot or Ctrl-C (which stops every running cell at a checkpoint, exit
130) loses at most the generations in progress. A cell already running (another
experiment.sh, or run.sh by hand) is left to it. A cell made with other settings
(--set, or a larger --generations) is refused: give the grid another --out.

At the end DIR/results.md, DIR/results.json and Fig. 5 per env are written over
the grid's cells; launch/results.sh DIR writes them on demand (over DIR/runs).
USAGE
}

case "${1:-}" in
  -h|--help) usage; exit 0 ;;
  "") usage >&2; exit 2 ;;
esac
# Once for the whole grid: every cell's run.sh skips it.
[ "${NSRL_SKIP_SETUP:-0}" = 1 ] || "$root/launch/setup.sh"
[ -x "$bin/experiment" ] || { echo "experiment.sh: $bin/experiment is not built: run launch/setup.sh" >&2; exit 2; }
exec "$bin/experiment" --run-sh "$root/launch/run.sh" "$@"
