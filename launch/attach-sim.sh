#!/usr/bin/env bash
# Attach more simulator processes to a run that is going on on this machine. Each
# sim joins through the run's shared memory with an id no live sim of the run holds,
# announces itself in its heartbeats, and the evolver tops it up with evaluations at
# once. It leaves when the run ends.
# Braced: bash reads the whole script before it runs any of it, so a checkout
# updated (git pull) under a running run cannot break that run at its end.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/attach-sim.sh RUN_DIR [options]

RUN_DIR              the directory of a running run (holds config.toml)

options:
  --sims N           how many sims to add (default 1)
  -h, --help         this text

Picks the lowest sim ids no live sim of the run holds and prints the new sims'
process ids, one a line. Their logs are RUN_DIR/logs/sim-N.log.
USAGE
}

die() { printf 'attach-sim.sh: %s (see launch/attach-sim.sh --help)\n' "$*" >&2; exit 2; }
fail() { printf 'attach-sim.sh: %s\n' "$*" >&2; exit 1; }
is_count() { [[ "$1" =~ ^[0-9]+$ ]]; }

[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; -*) die "the first argument must be RUN_DIR, got '$1'" ;; esac
run_dir=$1; shift
sims=1
while [ $# -gt 0 ]; do
  opt=$1
  case "$opt" in
    -h|--help) usage; exit 0 ;;
    --sims)
      [ $# -ge 2 ] || die "$opt needs a value"
      val=$2; shift 2 ;;
    *) die "unknown option '$opt'" ;;
  esac
  case "$opt" in
    --sims) is_count "$val" && [ "$val" -ge 1 ] && [ "$val" -le 1000 ] || die "--sims must be a whole number from 1 to 1000, got '$val'"; sims=$((10#$val)) ;;
  esac
done

# shellcheck source=launch/run-procs.sh
. "$root/launch/run-procs.sh"
resolve_run_dir
evolver_alive || fail "no evolver is running the run in $run_dir (start runs with launch/run.sh; a finished run takes no sims)"

# The run has room for transport.max_sims sims (the services are sized for them).
max_sims=$(sed -n '/^\[transport\]/,/^\[/s/^max_sims = \([0-9]*\)$/\1/p' "$run_dir/config.toml" | head -n 1)
[ -n "$max_sims" ] || fail "cannot read transport.max_sims from $run_dir/config.toml"

# Build only when the binaries are missing; a full set-up is minutes.
[ -x "$bin/sim-pool" ] || "$root/launch/setup.sh"

declare -A taken=()
for pid in $(run_procs sim-pool serve); do
  proc_args "$pid" || continue
  id=$(proc_opt --sim-id)
  [ -n "$id" ] && taken[$id]=1
done
[ $((${#taken[@]} + sims)) -le "$max_sims" ] \
  || fail "the run has ${#taken[@]} live sim(s) and room for $max_sims (transport.max_sims); cannot add $sims"

mkdir -p "$run_dir/logs"
pids=() ids=() starts=()
next=0
for ((n = 0; n < sims; n++)); do
  while [ -n "${taken[$next]:-}" ]; do next=$((next + 1)); done
  taken[$next]=1
  log="$run_dir/logs/sim-$next.log"
  # Appended: the log of the sim that had this id before (it died) is kept.
  starts+=("$(stat -c %s "$log" 2>/dev/null || echo 0)")
  nohup "$bin/sim-pool" serve --run-dir "$run_dir" --sim-id "$next" >>"$log" 2>&1 </dev/null &
  pids+=($!) ids+=("$next")
done

status=0
for ((n = 0; n < sims; n++)); do
  id=${ids[n]} pid=${pids[n]} log="$run_dir/logs/sim-${ids[n]}.log"
  joined=0
  wait_joined "$pid" "$log" "${starts[n]}" 600 || joined=$?
  case "$joined" in
    0) echo "attach-sim.sh: sim $id (pid $pid) attached to the run in $run_dir; log: $log" >&2; echo "$pid" ;;
    1) echo "attach-sim.sh: sim $id did not start (log: $log)" >&2; status=1 ;;
    *) echo "attach-sim.sh: sim $id (pid $pid) is still starting after 60 s; log: $log" >&2; echo "$pid" ;;
  esac
done
exit "$status"
}
