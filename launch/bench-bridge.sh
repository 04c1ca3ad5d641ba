#!/usr/bin/env bash
# Bridge bench: the same short NS-GA run twice in one go on this machine, once with
# two sims of its own and once with every sim behind the bridge (launch/run.sh
# --sims 0 --listen on loopback TCP, launch/join.sh --sims 2 in a second iceoryx2
# domain, as another host would run it). Prints JSON lines: episodes/s of the
# bridged run against the local one (target ratio 0.95), the slabs' bridge-to-bridge
# latency (p50, p99), and the bytes each generation put on the wire, per topic.
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

usage() {
  cat <<'USAGE'
usage: launch/bench-bridge.sh [--env ENV] [--generations G] [--sims N] [--seed S] [--rounds R] [--keep DIR]

--env ENV         default ant-maze
--generations G   default 20 (the rate leaves generation 0 out: the bridged run
                  waits there for the joined sims to start)
--sims N          sims of each run, local or joined (default 2)
--seed S          default 1
--rounds R        pairs of runs (default 2), the order alternating: local first, then
                  bridged first; the ratio is given per round (median, min, max)
--keep DIR        keep the run directories under DIR (default: a temporary folder,
                  removed at the end)

Both runs share the machine's cores with their bridges, so on a small machine the
ratio also prices the bridges' CPU, which a joined host's own cores would pay.
USAGE
}

env=ant-maze generations=20 sims=2 seed=1 rounds=2 keep=
while [ $# -gt 0 ]; do
  case "$1" in
    --env|--generations|--sims|--seed|--rounds|--keep)
      [ $# -ge 2 ] || { echo "bench-bridge: $1 needs a value" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "bench-bridge: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for n in "$generations" "$sims" "$seed" "$rounds"; do
  [[ "$n" =~ ^[0-9]+$ ]] || { echo "bench-bridge: expected a whole number, got '$n'" >&2; exit 2; }
done
[ "$generations" -ge 2 ] && [ "$sims" -ge 1 ] && [ "$rounds" -ge 1 ] || { echo "bench-bridge: --generations must be >= 2, --sims and --rounds >= 1" >&2; exit 2; }

out=${keep:-$(mktemp -d)}
mkdir -p "$out"
out=$(cd "$out" && pwd)
[ -n "$keep" ] || trap 'rm -rf "$out"' EXIT

"$root/launch/setup.sh"
export NSRL_SKIP_SETUP=1
args=("$env" --algo ns-ga --seed "$seed" --generations "$generations" --no-record)
fail() { echo "bench-bridge: $1 (its log: $2)" >&2; tail -3 "$2" >&2; exit 1; }

run_local() { # DIR
  bash "$root/launch/run.sh" "${args[@]}" --sims "$sims" --run-dir "$1" > "$1.log" 2>&1 || fail "the local run failed" "$1.log"
}
run_bridged() { # DIR: the run listens with no sim; a joined host (own runtime dir, own copy of the token) brings them
  local dir=$1 port run_pid
  port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
  bash "$root/launch/run.sh" "${args[@]}" --sims 0 --listen "tcp/127.0.0.1:$port" --run-dir "$dir" > "$dir.log" 2>&1 &
  run_pid=$!
  for _ in $(seq 600); do [ -s "$dir/join-token" ] && break; kill -0 "$run_pid" 2>/dev/null || break; sleep 0.05; done
  [ -s "$dir/join-token" ] || fail "the listening run did not start" "$dir.log"
  mkdir -p "$dir-host/runtime" && chmod 700 "$dir-host/runtime"
  install -m 600 "$dir/join-token" "$dir-host/join-token"
  XDG_RUNTIME_DIR="$dir-host/runtime" bash "$root/launch/join.sh" "tcp/127.0.0.1:$port" --sims "$sims" \
    --token "$dir-host/join-token" --dir "$dir-host/run" > "$dir-join.log" 2>&1 || fail "join.sh failed" "$dir-join.log"
  wait "$run_pid" || fail "the bridged run failed" "$dir.log"
}
for ((r = 1; r <= rounds; r++)); do
  rm -rf "$out/r$r"; mkdir -p "$out/r$r"
  if [ $((r % 2)) = 1 ]; then run_local "$out/r$r/local"; run_bridged "$out/r$r/bridged"
  else run_bridged "$out/r$r/bridged"; run_local "$out/r$r/local"; fi
done

python3 - "$out" "$env" "$generations" "$sims" "$rounds" <<'PY'
import json, statistics, sys
out, env, generations, sims, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
TARGET = 0.95

def metrics(run):
    return [json.loads(l) for l in open(f"{out}/{run}/metrics.jsonl")]

def rate(lines):
    # Generations 1.. only: generation 0 holds each run's start (and the join).
    first, last = lines[0], lines[-1]
    return (last["episodes"] - first["episodes"]) / (last["wall_s"] - first["wall_s"])

def report(log):
    lines = [l for l in open(log) if l.startswith("{")]
    return json.loads(lines[-1])

def spread(xs, digits):
    return {"median": round(statistics.median(xs), digits), "min": round(min(xs), digits), "max": round(max(xs), digits)}

local_rates, bridged_rates, ratios, p50, p99, same = [], [], [], [], [], True
for r in range(1, rounds + 1):
    local, bridged = metrics(f"r{r}/local"), metrics(f"r{r}/bridged")
    if local[-1]["episodes"] != bridged[-1]["episodes"]:
        sys.exit(f"bench-bridge: round {r}: the runs differ in episodes ({local[-1]['episodes']} local, {bridged[-1]['episodes']} bridged)")
    local_rates.append(rate(local)); bridged_rates.append(rate(bridged)); ratios.append(bridged_rates[-1] / local_rates[-1])
    same &= open(f"{out}/r{r}/local/archive.csv").read() == open(f"{out}/r{r}/bridged/archive.csv").read()
    run_side = report(f"{out}/r{r}/bridged/logs/bridge.log")["lanes"]
    p50.append(run_side["slabs"]["latency_p50_us"]); p99.append(run_side["slabs"]["latency_p99_us"])
print(json.dumps({
    "bench": "bridge_episodes_per_s", "env": env, "generations": generations, "sims": sims, "rounds": rounds,
    "local_episodes_per_s": spread(local_rates, 2), "bridged_episodes_per_s": spread(bridged_rates, 2),
    "ratio": spread(ratios, 3), "target": TARGET, "same_archive": same,
}))
print(json.dumps({
    "bench": "bridge_slab_latency", "env": env, "slabs_per_round": run_side["slabs"]["received"],
    "p50_us": spread(p50, 1), "p99_us": spread(p99, 1),
    "measured": "sending bridge's put to the receiving bridge's publish, one host",
}))
per_topic = {t: round((c["sent_bytes"] + c["received_bytes"]) / generations) for t, c in run_side.items()}
print(json.dumps({
    "bench": "bridge_bytes_per_generation", "env": env, "population": bridged[-1]["episodes"] // generations,
    "bytes": sum(per_topic.values()), "per_topic": per_topic,
    "counted": "payload bytes through the run's bridge, both ways (Zenoh's framing and TCP's not included)",
}))
PY
}
