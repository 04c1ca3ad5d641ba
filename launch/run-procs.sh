# Sourced by the attach scripts: the processes of one run directory on this machine.
# The scripts define die (bad input, exit 2) before they source it.

# Checks that $run_dir is a started run's directory and resolves it (pwd -P): the
# functions below compare it with other processes' --run-dir.
resolve_run_dir() {
  [ -d "$run_dir" ] || die "$run_dir does not exist"
  [ -f "$run_dir/config.toml" ] && [ -f "$run_dir/iceoryx2.toml" ] \
    || die "$run_dir is not a run directory (it needs config.toml and iceoryx2.toml; launch/run.sh makes them)"
  run_dir=$(cd "$run_dir" && pwd -P)
}

# The process ids of live NAME processes (e.g. evolver, sim-pool) started with
# SUBCOMMAND (e.g. run, serve) on this run directory: their --run-dir, resolved
# against their own working directory, is ours.
run_procs() {
  local name=$1 subcommand=$2 pid cwd dir
  for pid in $(pgrep -x "$name" || true); do
    cwd=$(readlink "/proc/$pid/cwd" 2>/dev/null) || continue
    proc_args "$pid" || continue
    [[ " ${args[*]} " == *" $subcommand "* ]] || continue
    dir=$(proc_opt --run-dir)
    [ -n "$dir" ] || continue
    [[ "$dir" == /* ]] || dir="$cwd/$dir"
    [ "$(cd "$dir" 2>/dev/null && pwd -P)" = "$run_dir" ] && echo "$pid"
  done
  return 0
}

# Reads process PID's arguments into the array `args`.
proc_args() {
  mapfile -d '' args 2>/dev/null < "/proc/$1/cmdline"
}

# The value of option OPT (`OPT VALUE` or `OPT=VALUE`) in `args`.
proc_opt() {
  local i
  for ((i = 0; i < ${#args[@]}; i++)); do
    case "${args[i]}" in
      "$1") echo "${args[i + 1]:-}"; return 0 ;;
      "$1"=*) echo "${args[i]#"$1"=}"; return 0 ;;
    esac
  done
}

evolver_alive() {
  [ -n "$(run_procs evolver run)" ]
}

# Waits until LOG, from byte START on, says "joined run" (status 0), or process
# PID stops first (1, having shown the log's tail); gives up after TENTHS tenths
# of a second (2: still starting).
wait_joined() {
  local pid=$1 log=$2 start=$3 tenths=$4 i
  for ((i = 0; i < tenths; i++)); do
    tail -c +$((start + 1)) "$log" | grep -q "joined run" && return 0
    if ! kill -0 "$pid" 2>/dev/null; then
      tail -c +$((start + 1)) "$log" | tail -n 20 >&2
      return 1
    fi
    sleep 0.1
  done
  return 2
}
