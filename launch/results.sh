#!/usr/bin/env bash
# The paper's Table 1, Fig. 5 and Figs. 6-8 from run directories (target/release/results).
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/results.sh RUN [RUN ...] [--out DIR]
       launch/results.sh GRID
       launch/results.sh RUN [RUN ...] --corridor-at EPISODES,...

RUN          a run directory (runs/NAME), or a folder of them (runs/): its
             subfolders that hold a config.toml are taken
--out DIR    where results.md, results.json, episodes_to_goal_ENV.png and
             archive_ENV.png go (default: results/)
GRID         a grid's folder (launch/experiment.sh --out GRID): its cells in
             GRID/runs that have run a generation, the results into GRID
--corridor-at EPISODES,...  instead: a row per run (Ant-Maze) with the furthest any
             BC of its archive got along the U corridor (the goal is 48) by each
             budget, e.g. 2500,5000 ("goal" once reached, "-" not run that far);
             writes nothing

Prints Table 1 as Markdown: per env, method and preset, how many runs reached the
goal and their mean episodes (generations) and wall seconds to it, beside the
paper's; then a row per run (outcome, generations, episodes, wall seconds, best
goal distance, sims, the RL step's share of the time); then a section per env
with its figures and the median run of each group. Fig. 5 is a box over each
group's runs that reached the goal, every run as a dot (one that did not, at the
episodes it ran), the paper's mean as a cross. Figs. 6-8 (archive_ENV.png) have a
row per method and preset (the preset named where a method has several): its
median run's archive (archive.csv) over the maze after 20, 40, 60, 80 and 100% of
that run's generations, the generations shown in each panel's title.

The median run of a group: its runs ranked, those that reached the goal by
episodes to it, then those that did not (worse than any that did) by best goal
distance; ties by seed; the middle one, the lower middle one for an even count.
A run counts up to the generation that first reached the goal (or to its limit);
a run still going is read as far as it has gone. results.json names each group's
median run (median_run) and every figure, with what each archive row shows.
USAGE
}

case "${1:-}" in
  -h|--help) usage; exit 0 ;;
  "") usage >&2; exit 2 ;;
esac
# A grid's folder (launch/experiment.sh --out DIR): its cells that have run a
# generation, its results beside them.
if [ $# -eq 1 ] && [ -d "$1/runs" ] && [ ! -e "$1/config.toml" ]; then
  grid=$1 cells=()
  for cell in "$grid"/runs/*/; do
    if [ -s "$cell/metrics.jsonl" ]; then cells+=("${cell%/}"); fi
  done
  [ ${#cells[@]} -gt 0 ] || { echo "results.sh: no cell of $grid/runs has run a generation yet" >&2; exit 2; }
  set -- "${cells[@]}" --out "$grid"
fi
[ -x "$bin/results" ] || { echo "results.sh: $bin/results is not built: run launch/setup.sh" >&2; exit 2; }
exec "$bin/results" "$@"
