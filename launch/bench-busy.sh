#!/usr/bin/env bash
# Sim utilisation bench: the same short NS-RL run twice in one go, once with the
# improvement step overlapped with evaluation (rl.schedule = overlapped, as nsrl+
# runs) and once in Algorithm 1's order (sequential), everything else equal; prints
# one JSON line per schedule (sim_busy over the run, against the 0.95 target) and
# one comparing their env steps per second.
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

usage() {
  cat <<'USAGE'
usage: launch/bench-busy.sh [--env ENV] [--preset P] [--generations G] [--sims N] [--seed S] [--keep DIR]

--env ENV         default ant-maze
--preset P        default nsrl+; the sequential run is the same preset with
                  --set rl.schedule=sequential
--generations G   default 20
--sims N          default: the machine's cores
--seed S          default 1
--keep DIR        keep both run directories under DIR (default: a temporary
                  folder, removed at the end)
USAGE
}

env=ant-maze preset=nsrl+ generations=20 sims=$(nproc) seed=1 keep=
while [ $# -gt 0 ]; do
  case "$1" in
    --env|--preset|--generations|--sims|--seed|--keep)
      [ $# -ge 2 ] || { echo "bench-busy: $1 needs a value" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "bench-busy: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for n in "$generations" "$sims" "$seed"; do
  [[ "$n" =~ ^[0-9]+$ ]] || { echo "bench-busy: expected a whole number, got '$n'" >&2; exit 2; }
done

out=${keep:-$(mktemp -d)}
mkdir -p "$out"
[ -n "$keep" ] || trap 'rm -rf "$out"' EXIT

run_one() { # schedule
  local dir="$out/$1"
  rm -rf "$dir"
  bash "$root/launch/run.sh" "$env" --algo ns-rl --preset "$preset" --seed "$seed" --sims "$sims" \
    --generations "$generations" --run-dir "$dir" --set "rl.schedule=$1" > "$out/$1.log" 2>&1 \
    || { echo "bench-busy: the $1 run failed (its log: $out/$1.log)" >&2; tail -3 "$out/$1.log" >&2; exit 1; }
}

# One after the other on the same machine, so both meet the same load.
run_one overlapped
run_one sequential

python3 - "$out" "$env" "$preset" "$generations" "$sims" <<'PY'
import json, sys
out, env, preset, generations, sims = sys.argv[1:]
TARGET = 0.95
rates = {}
for schedule in ("overlapped", "sequential"):
    lines = [json.loads(l) for l in open(f"{out}/{schedule}/metrics.jsonl")]
    last = lines[-1]
    rate = last["env_steps"] / last["wall_s"]
    rates[schedule] = rate
    print(json.dumps({
        "bench": "sim_busy", "env": env, "preset": preset, "schedule": schedule,
        "generations": len(lines), "sims": int(sims), "episodes": last["episodes"],
        "wall_s": round(last["wall_s"], 1), "env_steps_per_s": round(rate, 1),
        "sim_busy": last["sim_busy_run"], "learner_busy": last["learner_busy_run"],
        "target": TARGET, "ratio_to_target": round(last["sim_busy_run"] / TARGET, 3),
    }))
print(json.dumps({
    "bench": "sim_busy", "env": env, "figure": "overlapped env steps/s", "limit": "sequential env steps/s",
    "ratio": round(rates["overlapped"] / rates["sequential"], 3),
}))
PY
}
