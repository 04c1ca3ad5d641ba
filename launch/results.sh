#!/usr/bin/env bash
# The paper's Table 1 and Fig. 5 from run directories (target/release/results).
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/results.sh RUN [RUN ...] [--out DIR]
       launch/results.sh GRID

RUN          a run directory (runs/NAME), or a folder of them (runs/): its
             subfolders that hold a config.toml are taken
--out DIR    where results.md, results.json and episodes_to_goal_ENV.png go
             (default: results/)
GRID         a grid's folder (launch/experiment.sh --out GRID): its cells in
             GRID/runs that have run a generation, the results into GRID

Prints Table 1 as Markdown: per env, method and preset, how many runs reached the
goal and their mean episodes (generations) and wall seconds to it, beside the
paper's; then a row per run (outcome, generations, episodes, wall seconds, best
goal distance, sims, the RL step's share of the time). Fig. 5 is a box over each
group's runs that reached the goal, every run as a dot (one that did not, at the
episodes it ran), the paper's mean as a cross. A run counts up to the generation
that first reached the goal; a run still going is read as far as it has gone.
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
