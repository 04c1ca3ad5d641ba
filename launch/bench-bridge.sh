#!/usr/bin/env bash
# Bridge bench: the same short NS-GA run twice in one go on this machine, once with
# two sims of its own and once with every sim behind the bridge (launch/run.sh
# --sims 0 --listen on loopback TCP, launch/join.sh --sims 2 in a second iceoryx2
# domain, as another host would run it). Prints JSON lines: episodes/s of the
# bridged run against the local one (target ratio 0.95), the slabs' bridge-to-bridge
# latency (p50, p99), and the bytes each generation put on the wire, per topic.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

usage() {
  cat <<'USAGE'
usage: launch/bench-bridge.sh [--env ENV] [--generations G] [--sims N] [--seed S] [--keep DIR]

--env ENV         default ant-maze
--generations G   default 20 (the rate leaves generation 0 out: the bridged run
                  waits there for the joined sims to start)
--sims N          sims of each run, local or joined (default 2)
--seed S          default 1
--keep DIR        keep the run directories under DIR (default: a temporary folder,
                  removed at the end)

Both runs share the machine's cores with their bridges, so on a small machine the
ratio also prices the bridges' CPU, which a joined host's own cores would pay.
USAGE
}

env=ant-maze generations=20 sims=2 seed=1 keep=
while [ $# -gt 0 ]; do
  case "$1" in
    --env|--generations|--sims|--seed|--keep)
      [ $# -ge 2 ] || { echo "bench-bridge: $1 needs a value" >&2; exit 2; }
      declare "${1#--}=$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "bench-bridge: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for n in "$generations" "$sims" "$seed"; do
  [[ "$n" =~ ^[0-9]+$ ]] || { echo "bench-bridge: expected a whole number, got '$n'" >&2; exit 2; }
done
[ "$generations" -ge 2 ] && [ "$sims" -ge 1 ] || { echo "bench-bridge: --generations must be >= 2 and --sims >= 1" >&2; exit 2; }

out=${keep:-$(mktemp -d)}
mkdir -p "$out"
out=$(cd "$out" && pwd)
[ -n "$keep" ] || trap 'rm -rf "$out"' EXIT

"$root/launch/setup.sh"
export NSRL_SKIP_SETUP=1
args=("$env" --algo ns-ga --seed "$seed" --generations "$generations" --no-record)
fail() { echo "bench-bridge: $1 (its log: $2)" >&2; tail -3 "$2" >&2; exit 1; }

rm -rf "$out/local" "$out/bridged" "$out/host"
bash "$root/launch/run.sh" "${args[@]}" --sims "$sims" --run-dir "$out/local" > "$out/local.log" 2>&1 \
  || fail "the local run failed" "$out/local.log"

port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
bash "$root/launch/run.sh" "${args[@]}" --sims 0 --listen "tcp/127.0.0.1:$port" --run-dir "$out/bridged" > "$out/bridged.log" 2>&1 &
run_pid=$!
for _ in $(seq 600); do [ -s "$out/bridged/join-token" ] && break; kill -0 "$run_pid" 2>/dev/null || break; sleep 0.05; done
[ -s "$out/bridged/join-token" ] || fail "the listening run did not start" "$out/bridged.log"
# The joined host: its own runtime dir (its own iceoryx2 root), its copy of the token.
mkdir -p "$out/host/runtime" && chmod 700 "$out/host/runtime"
install -m 600 "$out/bridged/join-token" "$out/host/join-token"
XDG_RUNTIME_DIR="$out/host/runtime" bash "$root/launch/join.sh" "tcp/127.0.0.1:$port" --sims "$sims" \
  --token "$out/host/join-token" --dir "$out/host/run" > "$out/join.log" 2>&1 || fail "join.sh failed" "$out/join.log"
wait "$run_pid" || fail "the bridged run failed" "$out/bridged.log"

python3 - "$out" "$env" "$generations" "$sims" <<'PY'
import json, sys
out, env, generations, sims = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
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

local, bridged = metrics("local"), metrics("bridged")
if local[-1]["episodes"] != bridged[-1]["episodes"]:
    sys.exit(f"bench-bridge: the runs differ in episodes ({local[-1]['episodes']} local, {bridged[-1]['episodes']} bridged)")
r_local, r_bridged = rate(local), rate(bridged)
print(json.dumps({
    "bench": "bridge_episodes_per_s", "env": env, "generations": len(bridged), "sims": sims,
    "local_episodes_per_s": round(r_local, 2), "bridged_episodes_per_s": round(r_bridged, 2),
    "ratio": round(r_bridged / r_local, 3), "target": TARGET,
    "same_archive": open(f"{out}/local/archive.csv").read() == open(f"{out}/bridged/archive.csv").read(),
}))
run_side = report(f"{out}/bridged/logs/bridge.log")["lanes"]
slabs = run_side["slabs"]
print(json.dumps({
    "bench": "bridge_slab_latency", "env": env, "slabs": slabs["received"],
    "p50_us": slabs["latency_p50_us"], "p99_us": slabs["latency_p99_us"],
    "measured": "sending bridge's put to the receiving bridge's publish, one host",
}))
per_topic = {t: round((c["sent_bytes"] + c["received_bytes"]) / len(bridged)) for t, c in run_side.items()}
print(json.dumps({
    "bench": "bridge_bytes_per_generation", "env": env, "population": bridged[-1]["episodes"] // len(bridged),
    "bytes": sum(per_topic.values()), "per_topic": per_topic,
    "counted": "payload bytes through the run's bridge, both ways (Zenoh's framing and TCP's not included)",
}))
PY
