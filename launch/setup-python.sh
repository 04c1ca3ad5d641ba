#!/usr/bin/env bash
# launch/setup-python.sh REQUIREMENTS VENV: make VENV a Python venv holding exactly
# the pinned packages of REQUIREMENTS, from PyPI. Idempotent: a venv whose stamp
# says it was made from the same file is left as it is, and nothing is downloaded.
set -euo pipefail

python=${PYTHON:-python3}
die() { printf 'setup-python: error: %s\n' "$*" >&2; exit 1; }
usage() { echo "usage: launch/setup-python.sh REQUIREMENTS VENV" >&2; exit 2; }

[ $# -eq 2 ] || usage
reqs=$1 venv=$2
[ -f "$reqs" ] || { printf 'setup-python: no requirements file %s\n' "$reqs" >&2; exit 2; }
command -v "$python" >/dev/null || die "$python not found: install Python 3 with pip and venv"

stamp="$venv/.nsrl-requirements"
if [ -x "$venv/bin/python" ] && cmp -s "$reqs" "$stamp"; then
  exit 0
fi
printf 'setup-python: installing %s into %s\n' "$reqs" "$venv" >&2
rm -rf "$venv"
"$python" -m venv "$venv" || die "cannot create a venv at $venv (Debian: apt-get install python3-venv)"
# The stamp is written only once every package installed, so a half-done venv is redone.
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-input -r "$reqs" \
  || die "could not install $reqs from PyPI. Check that pypi.org (or your PIP_INDEX_URL) is reachable, then run it again."
cp "$reqs" "$stamp"
