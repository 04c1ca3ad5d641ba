#!/usr/bin/env bash
# Start a whole nsrl run on this machine: the evolver, a pool of sims, the
# learner(s) and the recorder, all in one run directory. Ctrl-C stops everything.
# Braced: bash reads the whole script before it runs any of it, so a checkout
# updated (git pull) under a running run cannot break that run at its end.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/run.sh ENV [options]
       launch/run.sh --resume RUN_DIR [--generations G] [--sims N] [--learners N] [--no-record]
                     [--listen ENDPOINT] [--remote-learners N]

ENV                  ant-maze, ant-push or ant-fall
--resume RUN_DIR     continue a stopped run from its last checkpoint, as if it had
                     never stopped (its config.toml decides env, algorithm, seed...);
                     with --generations G, under a new budget of G generations (a run
                     that spent its budget goes on; config.toml records G), as if it
                     had been started with G

options:
  --algo A           ns-rl (default), ns-ga, ns-es or ns-lc
  --preset P         paper (default) or authors-code: which source's hyperparameters;
                     nsrl+ (NS-RL and NS-GA only): beyond the paper, see README
  --sims N           simulator processes (default: the number of cores)
  --learners N       learner processes for NS-RL (default 1; the other methods use none)
  --generations G    stop after G generations if the goal is not reached (default 1000)
  --seed S           seed of the whole run (default 1)
  --run-dir DIR      where the run lives (default runs/DATE-ENV-ALGO)
  --no-record        do not record the slabs to RUN_DIR/recording.mcap
  --listen ENDPOINT  let sims and learners of other machines join (launch/join.sh),
                     e.g. tcp/0.0.0.0:7447; they present RUN_DIR/join-token. With
                     it, --sims 0 is allowed (every sim remote). Default: off, nothing
                     listens
  --tls-cert FILE, --tls-key FILE  with --listen tls/HOST:PORT: this machine's
                     certificate (PEM, naming the host joiners connect to) and its
                     private key (PEM, mode 600); joiners check it with --tls-ca
  --remote-learners N  with --listen, NS-RL: N more learners join from other machines
                     (launch/join.sh --learners N); the first generation waits for
                     them (up to an hour), so that none misses an episode
  --set KEY=VALUE    override any config.toml field, e.g. --set ga.population=20 (repeatable)
  -h, --help         this text

The run directory gets config.toml (fully resolved), metrics.jsonl (a line per
generation), archive.csv (every behaviour characteristic) and logs/ (one log per
process). The run ends with exit code 0 when the goal is reached or G generations
have passed.
USAGE
}

die() { printf 'run.sh: %s (see launch/run.sh --help)\n' "$*" >&2; exit 2; }
is_count() { [[ "$1" =~ ^[0-9]+$ ]]; }

[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; esac
resume=
if [ "$1" = --resume ]; then
  [ $# -ge 2 ] || die "--resume needs a run directory"
  resume=$2; shift 2
  [ -f "$resume/config.toml" ] || die "$resume is not a run directory (no config.toml)"
  [ -f "$resume/checkpoint.json" ] || die "$resume has no checkpoint.json to resume from"
  env_name=$(sed -n 's/^env = "\(.*\)"$/\1/p' "$resume/config.toml" | head -n 1)
else
  env_name=$1; shift
fi
case "$env_name" in
  ant-maze|ant-push|ant-fall) ;;
  *) die "unknown env '$env_name'; valid choices: ant-maze, ant-push, ant-fall" ;;
esac

algo=ns-rl preset=paper sims=$(nproc) learners= generations=1000 generations_given=0 seed=1 run_dir= record=1 listen= remote_learners=0 tls=()
overrides=() room=() sims_given=0 learners_given=0
while [ $# -gt 0 ]; do
  opt=$1
  case "$opt" in
    -h|--help) usage; exit 0 ;;
    --no-record) record=0; shift; continue ;;
    --algo|--preset|--sims|--learners|--generations|--seed|--run-dir|--set|--listen|--remote-learners|--tls-cert|--tls-key)
      [ $# -ge 2 ] || die "$opt needs a value"
      val=$2; shift 2 ;;
    *) die "unknown option '$opt'" ;;
  esac
  case "$opt" in
    --algo|--preset|--seed|--run-dir|--set)
      [ -z "$resume" ] || die "$opt cannot change a resumed run (edit nothing: it continues as configured)" ;;&
    --algo) case "$val" in ns-ga|ns-rl|ns-es|ns-lc) algo=$val ;; *) die "unknown --algo '$val'; valid choices: ns-ga, ns-rl, ns-es, ns-lc" ;; esac ;;
    --preset) case "$val" in paper|authors-code|nsrl+) preset=$val ;; *) die "unknown --preset '$val'; valid choices: paper, authors-code, nsrl+" ;; esac ;;
    --sims) is_count "$val" || die "--sims must be a whole number >= 1 (0 with --listen), got '$val'"; sims=$val sims_given=1; [ "$val" = 0 ] || room+=(--sims "$val") ;;
    --listen) [[ "$val" =~ ^(tcp|tls)/[^/]+:[0-9]+$ ]] || die "--listen takes a Zenoh endpoint like tcp/0.0.0.0:7447, got '$val'"; listen=$val ;;
    --learners) is_count "$val" || die "--learners must be a whole number >= 0, got '$val'"; learners=$val learners_given=1 ;;
    --remote-learners) is_count "$val" || die "--remote-learners must be a whole number >= 0, got '$val'"; remote_learners=$val ;;
    --generations) is_count "$val" && [ "$val" -ge 1 ] || die "--generations must be a whole number >= 1, got '$val'"; generations=$val generations_given=1 ;;
    --seed) is_count "$val" || die "--seed must be a whole number >= 0, got '$val'"; seed=$val ;;
    --run-dir) run_dir=$val ;;
    --set) overrides+=(--set "$val") ;;
    --tls-cert|--tls-key) tls+=("$opt" "$val") ;;
  esac
done
[ "$sims" != 0 ] || [ -n "$listen" ] || die "--sims must be a whole number >= 1, got '0' (0 only with --listen: every sim joins from another machine)"
# The bridge checks the files themselves; what the flags need is a usage question.
if [[ "$listen" == tls/* ]]; then
  [ ${#tls[@]} = 4 ] && [ "${tls[0]}" != "${tls[2]}" ] || die "--listen $listen needs --tls-cert FILE and --tls-key FILE (once each)"
elif [ ${#tls[@]} != 0 ]; then
  die "${tls[0]} is for --listen tls/HOST:PORT"
fi
if [ -n "$resume" ]; then
  run_dir=$resume
  algo=$(sed -n 's/^algo = "\(.*\)"$/\1/p' "$run_dir/config.toml" | head -n 1)
fi
if [ -z "$learners" ]; then
  if [ "$algo" = ns-rl ]; then learners=1; else learners=0; fi
fi
if [ "$remote_learners" != 0 ]; then
  [ -n "$listen" ] || die "--remote-learners needs --listen: the learners join from other machines through it"
  [ "$algo" = ns-rl ] || die "--remote-learners: only NS-RL has learners, this run is $algo"
fi
# The run's room for learner ids covers the joined ones too.
[ "$learners_given" = 0 ] && [ "$remote_learners" = 0 ] || room+=(--learners "$learners")
[ "$remote_learners" = 0 ] || room+=(--remote-learners "$remote_learners")
[ -n "$run_dir" ] || run_dir="$root/runs/$(date +%Y%m%d-%H%M%S)-$env_name-$algo"
[ -z "$resume" ] && [ -e "$run_dir/config.toml" ] && die "$run_dir already holds a run; pick another --run-dir (or --resume it)"

# Tests that already built the binaries skip the set-up.
[ "${NSRL_SKIP_SETUP:-0}" = 1 ] || "$root/launch/setup.sh"

# A live run's evolver holds RUN_DIR/evolver.lock (flock): refuse before starting sims
# that would join it (the evolver refuses too; this keeps the live run's logs whole).
if [ -n "$resume" ] && command -v flock >/dev/null && ! flock -n "$run_dir/evolver.lock" true; then
  die "$run_dir is in use by evolver pid $(cat "$run_dir/evolver.lock" 2>/dev/null); stop it before resuming"
fi

# Shared memory left by crashed runs of this machine (no live process) goes first.
"$bin/evolver" cleanup --stale || true

if [ -n "$resume" ]; then
  # A new budget is checked and recorded before any process starts (exit 2 if refused).
  [ "$generations_given" = 0 ] || "$bin/evolver" extend --run-dir "$run_dir" --generations "$generations" || exit $?
  run_id=$(sed -n 's/^run_id = "\(.*\)"$/\1/p' "$run_dir/config.toml" | head -n 1)
  resume_flag=--resume
else
  # Writes config.toml and the run's iceoryx2 settings; rejects bad --set values
  # before any process starts.
  run_id=$("$bin/evolver" init --run-dir "$run_dir" --env "$env_name" --algo "$algo" --preset "$preset" \
    --seed "$seed" --generations "$generations" ${overrides[@]+"${overrides[@]}"} ${room[@]+"${room[@]}"}) || exit 2
  resume_flag=
fi
run_dir=$(cd "$run_dir" && pwd)
# The run has room for transport.max_sims sims and max_learners learners: init
# refuses more, a resumed run is checked here, and the defaults stop there.
config_count() { sed -n "s/^$1 = \([0-9]*\)\$/\1/p" "$run_dir/config.toml" | head -n 1; }
max_sims=$(config_count max_sims) max_learners=$(config_count max_learners)
[ "$sims_given" = 1 ] || [ "$sims" -le "$max_sims" ] || sims=$max_sims
[ "$learners_given" = 1 ] || [ "$learners" -le "$max_learners" ] || learners=$max_learners
[ "$sims" -le "$max_sims" ] || die "--sims $sims is more than the run has room for: transport.max_sims = $max_sims"
[ "$learners" -le "$max_learners" ] || die "--learners $learners is more than the run has room for: transport.max_learners = $max_learners"
[ $((learners + remote_learners)) -le "$max_learners" ] || die "--learners $learners and --remote-learners $remote_learners are more than the run has room for: transport.max_learners = $max_learners"
mkdir -p "$run_dir/logs"
echo "run $run_id lives in $run_dir" >&2
echo "  $sims sim(s), $learners learner(s), recording $([ "$record" = 1 ] && echo on || echo off); logs in $run_dir/logs/" >&2

pids=()
stopping=0
# Messages once processes run: a terminal that hung up fails the write, and under
# `set -e` a failed echo would end run.sh before it stops and cleans up the run.
say() { printf '%s\n' "$*" >&2 2>/dev/null || true; }
stop_all() {
  # Everyone else leaves on the evolver's Finished/Aborted; whoever is left after a
  # grace period gets SIGTERM, then SIGKILL.
  local deadline=$((SECONDS + 5))
  while [ $SECONDS -lt $deadline ] && kill -0 "${pids[@]}" 2>/dev/null; do sleep 0.1; done
  kill -TERM "${pids[@]}" 2>/dev/null || true
  deadline=$((SECONDS + 3))
  while [ $SECONDS -lt $deadline ] && kill -0 "${pids[@]}" 2>/dev/null; do sleep 0.1; done
  kill -KILL "${pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
  "$bin/evolver" cleanup --run-dir "$run_dir" 2>>"$run_dir/logs/cleanup.log" || \
    echo "run.sh: could not clean the run's shared memory, see $run_dir/logs/cleanup.log" >&2
}
on_signal() {
  [ "$stopping" = 1 ] && return
  stopping=1
  say "run.sh: stopping run $run_id"
  kill -TERM "${pids[@]}" 2>/dev/null || true
  [ -n "${evolver_pid:-}" ] && kill -TERM "$evolver_pid" 2>/dev/null || true
}
# A hang-up (the SSH session or terminal went away) stops the run like Ctrl-C:
# the evolver checkpoints, everyone leaves, shared memory is cleaned.
trap on_signal INT TERM HUP

# Logs are appended, so a resumed run keeps what its earlier sessions logged; each
# session's part starts with a line that says when and how it started.
session_line="== run.sh: $([ -n "$resume" ] && echo resumed || echo started) run $run_id at $(date -u +%Y-%m-%dT%H:%M:%SZ) =="
log_of() { printf '%s\n' "$session_line" >>"$run_dir/logs/$1.log"; printf '%s' "$run_dir/logs/$1.log"; }

sim_pids=()
for ((i = 0; i < sims; i++)); do
  "$bin/sim-pool" serve --run-dir "$run_dir" --sim-id "$i" >>"$(log_of "sim-$i")" 2>&1 &
  pids+=($!) sim_pids+=($!)
done
if [ "$algo" = ns-rl ]; then
  for ((i = 0; i < learners; i++)); do
    "$bin/learner" serve --run-dir "$run_dir" --learner-id "$i" >>"$(log_of "learner-$i")" 2>&1 &
    pids+=($!)
  done
fi
if [ "$record" = 1 ] && [ -x "$bin/recorder" ]; then
  "$bin/recorder" --run-dir "$run_dir" >>"$(log_of recorder)" 2>&1 &
  pids+=($!)
fi
if [ -n "$listen" ]; then
  # Joiners' sims and learners get ids above this machine's.
  "$bin/bridge" listen --run-dir "$run_dir" --endpoint "$listen" "${tls[@]}" --first-sim-id "$sims" --first-learner-id "$learners" \
    >>"$(log_of bridge)" 2>&1 &
  bridge_pid=$!
  pids+=($bridge_pid)
  for _ in $(seq 100); do [ -s "$run_dir/join-token" ] || ! kill -0 "$bridge_pid" 2>/dev/null && break; sleep 0.05; done
  if ! kill -0 "$bridge_pid" 2>/dev/null; then
    say "run.sh: the bridge could not listen on $listen: $(tail -n 1 "$run_dir/logs/bridge.log")"
    on_signal
  else
    host=${listen#*/} port=${host##*:} host=${host%:*}
    [ "$host" != 0.0.0.0 ] || host=$(hostname -I 2>/dev/null | awk '{print $1}')
    say "  listening on $listen; on another machine (with a copy of $run_dir/join-token, mode 600):"
    say "    launch/join.sh ${listen%%/*}/${host:-HOST}:$port --token join-token$([ ${#tls[@]} = 0 ] || echo " --tls-ca CA.pem") --sims N$([ "$remote_learners" = 0 ] || echo " --learners $remote_learners")"
  fi
fi

# The evolver waits for the learners and the recorder started here before its first
# generation (so none misses a slab), then shows the progress: one line per
# generation, and who attaches or leaves. Its stderr goes through a tee that lives as
# long as the evolver writes: it ignores INT/TERM/HUP (the evolver ends on them, then
# closes the pipe) and keeps writing the log when the terminal is gone, so that the
# evolver never writes to a dead pipe (eprintln! panics on a failed write, before the
# final checkpoint).
expect=(--expect-learners "$([ "$algo" = ns-rl ] && echo "$((learners + remote_learners))" || echo 0)")
# Learners of other machines come when their user starts join.sh.
[ "$remote_learners" = 0 ] || expect+=(--join-timeout-s 3600)
[ "$record" = 1 ] && [ -x "$bin/recorder" ] && expect+=(--expect-recorder)
"$bin/evolver" run --run-dir "$run_dir" $resume_flag "${expect[@]}" \
  2> >(trap '' INT TERM HUP; exec tee --output-error=warn -a "$(log_of evolver)" >&2 2>/dev/null) \
  >"$run_dir/result.json" &
evolver_pid=$!
# A stop that came while the run was starting (before there was an evolver to pass it to).
if [ "$stopping" = 1 ]; then kill -TERM "$evolver_pid" 2>/dev/null || true; fi
# Wait for the evolver. A sim of ours that fails on its own (an exit status below
# 128: a config it refuses, a library that does not load) is said with its log's last
# line; once every sim started here has failed so and none is left, nothing can be
# evaluated and the run stops with status 1, its checkpoint kept for --resume. A sim
# ended by a signal (kill -9) is not such a failure: attach-sim.sh may replace it.
status= failed_sims=0 sims_failed_run=0
live_sims=(${sim_pids[@]+"${sim_pids[@]}"})
while [ -z "$status" ]; do
  done_pid=
  wait -n -p done_pid "$evolver_pid" ${live_sims[@]+"${live_sims[@]}"} && code=0 || code=$?
  # (bash leaves done_pid unset when a trapped signal interrupted the wait.)
  if [ -z "${done_pid:-}" ]; then
    # A trapped signal interrupted the wait: go on waiting unless the evolver ended.
    kill -0 "$evolver_pid" 2>/dev/null || { wait "$evolver_pid" && status=0 || status=$?; }
    continue
  fi
  [ "$done_pid" = "$evolver_pid" ] && { status=$code; break; }
  still=()
  for pid in "${live_sims[@]}"; do [ "$pid" = "$done_pid" ] || still+=("$pid"); done
  live_sims=(${still[@]+"${still[@]}"})
  [ "$code" -gt 0 ] && [ "$code" -lt 128 ] || continue
  failed_sims=$((failed_sims + 1))
  for ((i = 0; i < sims; i++)); do
    [ "${sim_pids[$i]}" = "$done_pid" ] && say "run.sh: sim $i exited with status $code: $(tail -n 1 "$run_dir/logs/sim-$i.log" 2>/dev/null)"
  done
  if [ "$failed_sims" = "$sims" ] && [ "$stopping" = 0 ]; then
    say "run.sh: every sim started here failed (logs in $run_dir/logs/); stopping the run"
    sims_failed_run=1
    on_signal
  fi
done
stop_all
[ "$sims_failed_run" = 1 ] && status=1
if [ "$status" = 0 ]; then
  say "run $run_id done: $(cat "$run_dir/result.json")"
  [ "$record" = 1 ] && say "  figures: launch/replay.sh $run_dir --report"
  say "  beside the paper's Table 1: launch/results.sh $run_dir"
else
  say "run $run_id ended with status $status; what it computed is in $run_dir"
fi
exit "$status"
}
