#!/usr/bin/env bash
# Join a run of another machine (started with launch/run.sh --listen ENDPOINT):
# a bridge plus N sims and M learners here, in this machine's own iceoryx2 domain
# of the run. They attach as local ones do and leave when the run ends.
# Braced: bash reads the whole script before it runs any of it, so a checkout
# updated (git pull) under a running run cannot break that run at its end.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/join.sh ENDPOINT [--sims N] [--learners N] [--token FILE] [--tls-ca FILE] [--dir DIR]

ENDPOINT        the run's, as launch/run.sh --listen printed it (e.g. tcp/10.0.0.5:7447)
--sims N        simulator processes here (default: the number of cores)
--learners N    learner processes here (default 0)
--token FILE    the run's join token, a copy of RUN_DIR/join-token, mode 600
                (default: ./join-token)
--tls-ca FILE   with a tls/ ENDPOINT: the CA certificate (PEM) the run's certificate
                must be signed by
--dir DIR       this machine's directory of the run: its config, logs/ (default:
                a new directory under /tmp)
USAGE
}

die() { printf 'join.sh: %s (see launch/join.sh --help)\n' "$*" >&2; exit 2; }
is_count() { [[ "$1" =~ ^[0-9]+$ ]]; }

[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; esac
endpoint=$1; shift
[[ "$endpoint" =~ ^(tcp|tls)/[^/]+:[0-9]+$ ]] || die "ENDPOINT must look like tcp/HOST:PORT, got '$endpoint'"
sims=$(nproc) learners=0 token=join-token dir= tls_ca=()
while [ $# -gt 0 ]; do
  opt=$1
  case "$opt" in
    -h|--help) usage; exit 0 ;;
    --sims|--learners|--token|--tls-ca|--dir) [ $# -ge 2 ] || die "$opt needs a value"; val=$2; shift 2 ;;
    *) die "unknown option '$opt'" ;;
  esac
  case "$opt" in
    --sims) is_count "$val" || die "--sims must be a whole number, got '$val'"; sims=$val ;;
    --learners) is_count "$val" || die "--learners must be a whole number, got '$val'"; learners=$val ;;
    --token) token=$val ;;
    --dir) dir=$val ;;
    --tls-ca) tls_ca=(--tls-ca "$val") ;;
  esac
done
if [[ "$endpoint" == tls/* ]]; then
  [ ${#tls_ca[@]} = 2 ] || die "a tls/ ENDPOINT needs --tls-ca FILE"
elif [ ${#tls_ca[@]} != 0 ]; then
  die "--tls-ca is for a tls/ ENDPOINT"
fi
[ $((sims + learners)) -ge 1 ] || die "nothing to join with: --sims and --learners are both 0"
[ -f "$token" ] || die "no token file '$token' (copy RUN_DIR/join-token from the run's machine, mode 600)"
[ -n "$dir" ] || dir=$(mktemp -d /tmp/nsrl-join.XXXXXX)
[ ! -e "$dir/join.json" ] || die "$dir already holds a joined run; give another --dir"
mkdir -p "$dir/logs"
dir=$(cd "$dir" && pwd)

[ "${NSRL_SKIP_SETUP:-0}" = 1 ] || "$root/launch/setup.sh"

say() { printf '%s\n' "$*" >&2 2>/dev/null || true; }
pids=()
on_signal() {
  say "join.sh: leaving"
  kill -TERM "${pids[@]}" 2>/dev/null || true
}
trap on_signal INT TERM HUP

# Shared memory left by crashed runs or joins of this machine (no live process) goes first.
"$bin/evolver" cleanup --stale 2>>"$dir/logs/cleanup.log" || true

"$bin/bridge" join --endpoint "$endpoint" "${tls_ca[@]}" --token "$token" --run-dir "$dir" --sims "$sims" --learners "$learners" \
  >>"$dir/logs/bridge.log" 2>&1 &
bridge_pid=$!
pids+=($bridge_pid)
# The bridge writes join.json once the run gave it a place (ids, domain).
until [ -s "$dir/join.json" ]; do
  if ! kill -0 "$bridge_pid" 2>/dev/null; then
    wait "$bridge_pid" && code=0 || code=$?
    say "join.sh: could not join $endpoint: $(tail -n 1 "$dir/logs/bridge.log")"
    exit "$([ "$code" = 0 ] && echo 1 || echo "$code")"
  fi
  sleep 0.05
done
field() { sed -n "s/.*\"$1\":\([0-9]*\).*/\1/p" "$dir/join.json"; }
first_sim=$(field first_sim_id) first_learner=$(field first_learner_id)
say "joined the run at $endpoint: $sims sim(s) from id $first_sim, $learners learner(s) from id $first_learner; logs in $dir/logs/"

workers=()
for ((i = 0; i < sims; i++)); do
  id=$((first_sim + i))
  "$bin/sim-pool" serve --run-dir "$dir" --sim-id "$id" >>"$dir/logs/sim-$id.log" 2>&1 &
  pids+=($!) workers+=($!)
done
for ((i = 0; i < learners; i++)); do
  id=$((first_learner + i))
  "$bin/learner" serve --run-dir "$dir" --learner-id "$id" >>"$dir/logs/learner-$id.log" 2>&1 &
  pids+=($!) workers+=($!)
done

# The workers leave when the run ends (or its evolver is gone); the bridge follows
# once it has passed the end on.
status=0
for pid in "${workers[@]}"; do wait "$pid" || status=$?; done
deadline=$((SECONDS + 5))
while [ $SECONDS -lt $deadline ] && kill -0 "$bridge_pid" 2>/dev/null; do sleep 0.1; done
kill -TERM "$bridge_pid" 2>/dev/null || true
wait "$bridge_pid" 2>/dev/null || true
"$bin/evolver" cleanup --run-dir "$dir" 2>>"$dir/logs/cleanup.log" || say "join.sh: could not clean this machine's shared memory of the run, see $dir/logs/cleanup.log"
say "join.sh: the run at $endpoint is over here"
exit "$status"
}
