#!/usr/bin/env bash
# Attach one more learner process to a run that is going on on this machine.
# The learner joins through the run's shared memory, announces itself in its
# heartbeats, and the evolver starts giving it improvement jobs. It leaves when the
# run ends. It first warms its replay from the run's recording (as far as it is
# written), then takes the episodes published after it attached.
# Braced: bash reads the whole script before it runs any of it, so a checkout
# updated (git pull) under a running run cannot break that run at its end.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/attach-learner.sh RUN_DIR [options]

RUN_DIR              the directory of a running run (holds config.toml)

options:
  --learner-id N     the learner's id in the run (default: the lowest N with no
                     RUN_DIR/logs/learner-N.log yet)
  --device D         auto (default: CUDA when usable), cpu or cuda
  --threads T        torch threads (default 1)
  -h, --help         this text

Prints the learner's process id. Its log is RUN_DIR/logs/learner-N.log.
USAGE
}

die() { printf 'attach-learner.sh: %s (see launch/attach-learner.sh --help)\n' "$*" >&2; exit 2; }
fail() { printf 'attach-learner.sh: %s\n' "$*" >&2; exit 1; }
is_count() { [[ "$1" =~ ^[0-9]+$ ]]; }

[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; -*) die "the first argument must be RUN_DIR, got '$1'" ;; esac
run_dir=$1; shift
learner_id= device=auto threads=
while [ $# -gt 0 ]; do
  opt=$1
  case "$opt" in
    -h|--help) usage; exit 0 ;;
    --learner-id|--device|--threads)
      [ $# -ge 2 ] || die "$opt needs a value"
      val=$2; shift 2 ;;
    *) die "unknown option '$opt'" ;;
  esac
  case "$opt" in
    --learner-id) is_count "$val" && [ "$val" -le 4294967295 ] || die "--learner-id must be a whole number >= 0, got '$val'"; learner_id=$val ;;
    --device) case "$val" in auto|cpu|cuda) device=$val ;; *) die "unknown --device '$val'; valid choices: auto, cpu, cuda" ;; esac ;;
    --threads) is_count "$val" && [ "$val" -ge 1 ] || die "--threads must be a whole number >= 1, got '$val'"; threads=$val ;;
  esac
done

# shellcheck source=launch/run-procs.sh
. "$root/launch/run-procs.sh"
resolve_run_dir
evolver_alive || fail "no evolver is running the run in $run_dir (start runs with launch/run.sh; a finished run takes no learners)"

# Build only when the binaries are missing; a full set-up is minutes.
[ -x "$bin/learner" ] || "$root/launch/setup.sh"

mkdir -p "$run_dir/logs"
if [ -z "$learner_id" ]; then
  learner_id=0
  while [ -e "$run_dir/logs/learner-$learner_id.log" ]; do learner_id=$((learner_id + 1)); done
fi
log="$run_dir/logs/learner-$learner_id.log"
# Appended, not truncated: if that id is still in use, its learner's log survives
# (the new learner refuses the id and says so below).
start=$(stat -c %s "$log" 2>/dev/null || echo 0)
nohup "$bin/learner" serve --run-dir "$run_dir" --learner-id "$learner_id" --device "$device" \
  ${threads:+--threads "$threads"} >>"$log" 2>&1 </dev/null &
pid=$!

# Until it has joined (libtorch and, with CUDA, the device take a few seconds),
# a learner that stops at once has failed: show why.
joined=0
wait_joined "$pid" "$log" "$start" 600 || joined=$?
[ "$joined" != 1 ] || fail "learner $learner_id did not start (log: $log)"
if [ "$joined" = 0 ]; then
  echo "attach-learner.sh: learner $learner_id (pid $pid) attached to the run in $run_dir; log: $log" >&2
else
  echo "attach-learner.sh: learner $learner_id (pid $pid) is still starting after 60 s; log: $log" >&2
fi
echo "$pid"
exit
}
