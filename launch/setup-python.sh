#!/usr/bin/env bash
# launch/setup-python.sh REQUIREMENTS VENV [MODULE...]: make VENV a Python venv holding
# exactly the pinned packages of REQUIREMENTS, from PyPI (or PIP_INDEX_URL), then check
# that their dependencies are all there (pip check) and that each MODULE imports.
# launch/setup.sh makes .deps/py with it from launch/python-requirements.txt, and
# tests/foxglove.rs calls it so a test run without set-up gets the venv too.
# Idempotent: a venv whose stamp names the same Python and pins is left as it is, and
# nothing is downloaded. PYTHON=python3.12 picks the Python (default python3).
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{
set -euo pipefail

python=${PYTHON:-python3}
say() { printf 'setup-python: %s\n' "$*" >&2; }
die() { printf 'setup-python: error: %s\n' "$*" >&2; exit 1; }
usage() { echo "usage: launch/setup-python.sh REQUIREMENTS VENV [MODULE...]" >&2; exit 2; }

[ $# -ge 2 ] || usage
reqs=$1 venv=$2
shift 2
[ -f "$reqs" ] || { printf 'setup-python: no requirements file %s\n' "$reqs" >&2; exit 2; }
command -v "$python" >/dev/null || die "$python not found: install Python 3 with pip and venv"

# The stamp names the Python and the pins, not the comments: a change of either remakes
# the venv. It is written last, so a half-made venv is made again.
stamp="$venv/.nsrl-installed"
want="$("$python" --version 2>&1) $(grep -v -e '^[[:space:]]*#' -e '^[[:space:]]*$' "$reqs" | tr '\n' ' ')"
if [ -x "$venv/bin/python" ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
  say "$venv is up to date with $reqs: nothing to install"
  exit 0
fi

say "installing the packages of $reqs into $venv"
logs="$(dirname "$venv")/logs"
log="$logs/$(basename "$venv")-install.log"
mkdir -p "$logs"
rm -rf "$venv"
"$python" -m venv "$venv" >"$log" 2>&1 \
  || die "cannot create a venv at $venv: $(tail -n 1 "$log") (Debian/Ubuntu: apt-get install python3-venv; its output: $log)"
# --no-deps and wheels only: exactly the pins, nothing resolved or built here. -vv:
# only at that level does pip say that it could not reach the index.
if ! "$venv/bin/python" -m pip install -vv --disable-pip-version-check --no-input \
    --no-deps --only-binary=:all: --requirement "$reqs" >>"$log" 2>&1; then
  if grep -q -i 'No space left on device' "$log"; then
    die "the disk filled up while installing $reqs into $venv: free some space and run it again (pip's output: $log)"
  elif grep -q -i -E 'Could not fetch URL|Failed to establish a new connection|Name or service not known|Temporary failure in name resolution|Network is unreachable|Connection (refused|reset)|timed out' "$log"; then
    die "could not reach the package index to install $reqs. Check that pypi.org (or your PIP_INDEX_URL) is reachable, then run it again (pip's output: $log)"
  fi
  last=$(grep '^ERROR:' "$log" | tail -n 1) || last=$(grep -v -e '^[[:space:]]*$' "$log" | tail -n 1) || true
  die "pip could not install $reqs: ${last:-no output} (pip's output: $log)"
fi
# With --no-deps a dependency left out of the pins, or pinned at a version another
# package does not accept, would go unnoticed until an import.
check=$("$venv/bin/python" -m pip check --disable-pip-version-check 2>&1) \
  || die "the pins of $reqs do not fit together: $(head -n 1 <<<"$check")"
if [ $# -gt 0 ]; then
  imports=$(IFS=,; echo "$*")
  "$venv/bin/python" -c "import $imports" >>"$log" 2>&1 \
    || die "the venv in $venv cannot import its packages: $(tail -n 1 "$log") (its output: $log)"
fi
echo "$want" > "$stamp"
say "installed the packages of $reqs into $venv"
}
