#!/usr/bin/env bash
# One-time set-up: check the prerequisites, fetch MuJoCo and libtorch from PyPI into
# .deps/ (git-ignored), check them, make the Python environment of launch/load_run.py
# and the Foxglove test (.deps/py) and build the release binaries. Idempotent: a
# second run downloads nothing and only lets cargo confirm the build is fresh.
#
#   launch/setup.sh --check   only check the prerequisites (README, What you need):
#                   each one missing is named, with what to install, in one line
#                   and exit code 2; nothing is downloaded or built.
#   NSRL_TORCH=cpu  (default) slim install: torch without its CUDA packages,
#                   plus the two small CUDA runtime wheels libtorch_cpu.so needs.
#   NSRL_TORCH=cuda full install with every nvidia package (~4.7 GB), for a GPU.
#   NSRL_SKIP_BUILD=1  fetch and check only.
#   NSRL_DEPS=DIR   fetch into DIR instead of .deps (with NSRL_SKIP_BUILD=1 only:
#                   the build reads .deps); the tests fail downloads there.
#   PYTHON=python3.12  the Python whose pip fetches the wheels and which runs load_run.py.
set -euo pipefail
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{

MUJOCO_VERSION=3.17.0
TORCH_VERSION=2.13.0
CUDA_RUNTIME_VERSION=13.0.96
CUDA_CUPTI_VERSION=13.0.85
# The CPython versions whose wheels exist for everything set-up installs: torch
# 2.13.0 has them for 3.10-3.14, MuJoCo 3.17.0 for 3.10-3.15, and the Python
# environment's numpy and pandas (launch/python-requirements.txt) from 3.11 on.
PYTHON_MIN=3.11
PYTHON_MAX=3.14
# torch's Linux wheels are manylinux_2_28: glibc 2.28 or newer, x86_64 or aarch64.
GLIBC_MIN=2.28
WHEEL_MACHINES="x86_64 aarch64"

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps=${NSRL_DEPS:-$root/.deps}
wheels="$deps/wheels"
site="$deps/site"
# The Python environment of load_run.py and the Foxglove test: a venv beside site/
# (which is a pip --target folder of libraries for the build, not an environment to
# run Python in).
pyenv="$deps/py"
py_requirements="$root/launch/python-requirements.txt"
mode=${NSRL_TORCH:-cpu}
python=${PYTHON:-python3}
rustc=${RUSTC:-rustc}
# The C++ compiler torch-sys builds its bindings with (the cc crate's choice).
cxx=${CXX:-c++}

say() { printf 'setup: %s\n' "$*" >&2; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

# Bad input and missing prerequisites: one line saying what to do, exit 2.
refuse() { printf 'setup: error: %s\n' "$*" >&2; exit 2; }

check_only=0
case "${1:-}" in
  "") ;;
  --check) check_only=1 ;;
  -h|--help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed -e '$d' -e 's/^# \{0,1\}//'; exit 0 ;;
  *) refuse "unknown argument '$1'; launch/setup.sh takes only --check (or --help)" ;;
esac
[ $# -le 1 ] || refuse "launch/setup.sh takes one argument at most, got $#"
case "$mode" in
  cpu|cuda) ;;
  *) refuse "NSRL_TORCH must be 'cpu' or 'cuda', got '$mode'" ;;
esac
[ "$deps" = "$root/.deps" ] || [ "${NSRL_SKIP_BUILD:-0}" = 1 ] \
  || refuse "NSRL_DEPS=$deps needs NSRL_SKIP_BUILD=1: the build reads .deps (.cargo/config.toml)"

# version_at_least A B: whether dotted version A >= B.
version_at_least() {
  local IFS=. i
  local -a a=($1) b=($2)
  for ((i = 0; i < ${#b[@]}; i++)); do
    ((10#${a[i]:-0} > 10#${b[i]})) && return 0
    ((10#${a[i]:-0} < 10#${b[i]})) && return 1
  done
  return 0
}

# The workspace's rust-version (Cargo.toml): what its dependencies need (mujoco-rs 7).
rust_min=$(sed -n 's/^rust-version = "\(.*\)"$/\1/p' "$root/Cargo.toml" | head -n 1)
[ -n "$rust_min" ] || die "no rust-version in $root/Cargo.toml"

check_rust() {
  local install="install Rust >= $rust_min (https://rustup.rs)" out version
  command -v "$rustc" >/dev/null || refuse "$rustc not found: $install"
  command -v cargo >/dev/null || refuse "cargo not found: $install"
  out=$(cd "$root" && "$rustc" --version 2>&1) || refuse "$rustc --version failed ($out): $install"
  version=$(sed -n 's/^rustc \([0-9][0-9.]*\).*/\1/p' <<<"$out" | head -n 1)
  [ -n "$version" ] || refuse "cannot read a version from '$rustc --version' ($out): $install"
  version_at_least "$version" "$rust_min" \
    || refuse "Rust $version is older than the $rust_min this workspace needs (mujoco-rs 7 requires it): run 'rustup update stable', or $install"
}

check_cxx() {
  local install="install g++ (Debian/Ubuntu: apt-get install g++; Fedora: dnf install gcc-c++)" tmp
  command -v cc >/dev/null || refuse "no C compiler 'cc' (Rust links with it): $install"
  command -v "$cxx" >/dev/null || refuse "no C++ compiler '$cxx' (torch-sys compiles libtorch's C++ bindings with it): $install"
  # A program with the C++ standard library, linked with OpenMP's runtime as torch-sys links it.
  tmp=$(mktemp -d)
  if ! printf '#include <vector>\nint main() { return std::vector<int>(1).size() - 1; }\n' \
      | "$cxx" -std=c++17 -x c++ - -o "$tmp/a.out" -lgomp >"$tmp/log" 2>&1; then
    local why; why=$(grep -m 1 -i 'error' "$tmp/log" || head -n 1 "$tmp/log")
    rm -rf "$tmp"
    refuse "the C++ compiler '$cxx' cannot build and link a C++17 program with libgomp (${why:-no output}): $install"
  fi
  rm -rf "$tmp"
}

check_python() {
  local install="install CPython $PYTHON_MIN to $PYTHON_MAX with pip (Debian/Ubuntu: apt-get install python3 python3-pip python3-venv), or name one with PYTHON=python3.X"
  local out version impl machine libc libc_version
  command -v "$python" >/dev/null || refuse "$python not found: $install"
  out=$("$python" --version 2>&1) || refuse "'$python --version' failed ($out): $install"
  version=$(sed -n 's/^Python \([0-9][0-9.]*\).*/\1/p' <<<"$out" | head -n 1)
  [ -n "$version" ] || refuse "cannot read a version from '$python --version' ($out): $install"
  local minor=${version%.*}
  [[ "$version" == *.*.* ]] || minor=$version
  if ! version_at_least "$minor" "$PYTHON_MIN" || ! version_at_least "$PYTHON_MAX" "$minor"; then
    refuse "$python is Python $version; set-up needs CPython $PYTHON_MIN to $PYTHON_MAX (torch $TORCH_VERSION has no wheels past $PYTHON_MAX, the loader's numpy and pandas none before $PYTHON_MIN): $install"
  fi
  read -r impl machine libc libc_version < <("$python" -c 'import sys, platform; print(sys.implementation.name, platform.machine(), *(platform.libc_ver() if any(platform.libc_ver()) else ("none", "0")))') \
    || refuse "$python cannot run a one-line script: $install"
  [ "$impl" = cpython ] || refuse "$python is $impl $version, not CPython, for which torch has no wheels: $install"
  [[ " $WHEEL_MACHINES " == *" $machine "* ]] \
    || refuse "torch $TORCH_VERSION has Linux wheels for $WHEEL_MACHINES only, and this machine is $machine"
  [ "$libc" = glibc ] && version_at_least "$libc_version" "$GLIBC_MIN" \
    || refuse "torch $TORCH_VERSION's wheels need glibc >= $GLIBC_MIN, and this system has $libc $libc_version: use a Linux distribution with glibc >= $GLIBC_MIN (Debian 10+, Ubuntu 20.04+, RHEL 8+)"
  "$python" -m pip --version >/dev/null 2>&1 \
    || refuse "pip not found for $python (Python $version): install it (Debian/Ubuntu: apt-get install python3-pip; elsewhere: $python -m ensurepip --upgrade)"
  "$python" -c 'import venv, ensurepip' >/dev/null 2>&1 \
    || refuse "$python (Python $version) cannot make virtual environments, which launch/load_run.py runs in: install venv (Debian/Ubuntu: apt-get install python3-venv)"
  python_desc="CPython $version on $machine"
}

check_rust
check_cxx
check_python
if [ "$check_only" = 1 ]; then
  say "prerequisites found: $("$rustc" --version), C++ compiler $cxx, $python_desc with pip and venv"
  exit 0
fi

# pip_failed SPEC LOG: exit with what a failed pip call's output (LOG) says went
# wrong: the network only when pip could not reach the index. pip says that it could
# not only at -vv ("Could not fetch URL ...: connection error"); at its default
# level an unreachable index reads like one without the wheel.
pip_failed() {
  local spec=$1 log=$2 last
  local unreachable='Failed to establish a new connection|Name or service not known|Temporary failure in name resolution|Network is unreachable|No route to host|Connection (refused|reset|aborted)|timed out|ReadTimeout|ProxyError|SSLError|Max retries exceeded'
  if grep -q -i 'No space left on device' "$log"; then
    die "the disk filled up while fetching $spec: free some space where $deps is (set-up needs about 2 GB there) and run launch/setup.sh again (pip's output: $log)"
  elif grep -q -i -E "Could not fetch URL|$unreachable" "$log"; then
    # pip's words for the cause: the innermost of its nested errors.
    local cause
    cause=$(grep -i -o -E "($unreachable)[^)(']*" "$log" | grep -v -i '^Max retries' | head -n 1) || true
    die "could not reach the package index to fetch $spec (pip: ${cause:-Could not fetch URL}). Check that pypi.org (or your PIP_INDEX_URL) is reachable, then run launch/setup.sh again; wheels already fetched are kept in $wheels (pip's output: $log)"
  elif grep -q -i 'not a trusted or secure host and is being ignored' "$log"; then
    die "pip ignored the index it was given for $spec: plain http to a host it does not trust. Use an https index, or name the host in PIP_TRUSTED_HOST (pip's output: $log)"
  elif grep -q -i -E 'No matching distribution|Could not find a version that satisfies' "$log"; then
    die "the package index has no wheel of $spec for $python_desc (pip's output: $log)"
  fi
  last=$(grep -v -e '^[[:space:]]*$' "$log" | tail -n 1)
  die "pip could not fetch $spec: ${last:-no output} (pip's output: $log)"
}

# The version a dist-info folder in $site records for a package, or nothing.
installed_version() {
  local meta
  meta=$(ls -d "$site/$1"-*.dist-info 2>/dev/null | head -n 1) || true
  [ -n "$meta" ] && sed -n 's/^Version: //p' "$meta/METADATA"
}

# wheel_of PACKAGE==VERSION: the downloaded wheel's path, downloading it once into .deps/wheels.
wheel_of() {
  local spec=$1 name=${1%%==*} version=${1##*==}
  local dist=${name//-/_} whl
  whl=$(ls "$wheels/$dist-$version-"*.whl 2>/dev/null | head -n 1) || true
  if [ -z "$whl" ]; then
    say "downloading $spec"
    mkdir -p "$wheels"
    mkdir -p "$deps/logs"
    local log="$deps/logs/pip-download.log"
    "$python" -m pip download -vv --no-deps --only-binary=:all: --dest "$wheels" "$spec" >"$log" 2>&1 \
      || pip_failed "$spec" "$log"
    whl=$(ls "$wheels/$dist-$version-"*.whl 2>/dev/null | head -n 1) || true
    [ -n "$whl" ] || die "pip reported success but no wheel for $spec is in $wheels"
  fi
  echo "$whl"
}

# install_all PACKAGE==VERSION...: make .deps/site hold exactly these packages.
# pip --target replaces whole top-level folders (the nvidia/ namespace is shared),
# so all go in one pip call.
install_all() {
  local spec name version files=()
  for spec in "$@"; do files+=("$(wheel_of "$spec")"); done
  say "installing $* into .deps/site"
  rm -rf "$site"
  "$python" -m pip install --quiet --no-deps --no-index --no-compile --target "$site" "${files[@]}" 2>&1 \
    | grep -v -e 'Running pip as the' >&2 || true
  for spec in "$@"; do
    name=${spec%%==*}; version=${spec##*==}
    [ "$(installed_version "${name//-/_}")" = "$version" ] || die "$spec did not install into $site (see the pip output above)"
  done
}

packages=("mujoco==$MUJOCO_VERSION" "torch==$TORCH_VERSION"
          "nvidia-cuda-runtime==$CUDA_RUNTIME_VERSION" "nvidia-cuda-cupti==$CUDA_CUPTI_VERSION")
if [ "$mode" = cuda ]; then
  # torch's own metadata names the exact nvidia wheels of its CUDA build.
  torch_whl=$(wheel_of "torch==$TORCH_VERSION")
  reqs=$("$python" - "$torch_whl" <<'PY'
import sys, zipfile, re
with zipfile.ZipFile(sys.argv[1]) as z:
    meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    for line in z.read(meta).decode().splitlines():
        m = re.match(r"Requires-Dist: (nvidia-[A-Za-z0-9_.-]+==[^ ;]+)", line)
        if m and "extra ==" not in line:
            print(m.group(1))
PY
)
  for req in $reqs; do
    case "$req" in nvidia-cuda-runtime==*|nvidia-cuda-cupti==*) ;; *) packages+=("$req") ;; esac
  done
fi
# The stamp is written only once the checks below pass, so a half-done install is redone.
stamp="$site/.nsrl-installed"
if [ "$(cat "$stamp" 2>/dev/null)" != "${packages[*]}" ]; then
  install_all "${packages[@]}"
fi

# Checks of what we got: the files the build links against.
mujoco_lib="$site/mujoco/libmujoco.so.$MUJOCO_VERSION"
[ -f "$mujoco_lib" ] || die "MuJoCo wheel lacks $mujoco_lib"
ln -sf "libmujoco.so.$MUJOCO_VERSION" "$site/mujoco/libmujoco.so"  # build.rs looks for this name
for f in lib/libtorch_cpu.so lib/libc10.so include/torch/csrc/api/include/torch/torch.h; do
  [ -e "$site/torch/$f" ] || die "torch wheel lacks torch/$f"
done
torch_version=$(sed -n 's/^__version__ = .\([^+'"'"'"]*\).*/\1/p' "$site/torch/version.py" | head -n 1)
[ "$torch_version" = "$TORCH_VERSION" ] || die "torch/version.py says '$torch_version', expected $TORCH_VERSION"
ls "$site"/nvidia/*/lib/libcudart.so.* >/dev/null 2>&1 || die "libcudart missing from .deps/site/nvidia"
ls "$site"/nvidia/*/lib/libcupti.so.* >/dev/null 2>&1 || die "libcupti missing from .deps/site/nvidia"
echo "${packages[*]}" > "$stamp"
say "MuJoCo $MUJOCO_VERSION and libtorch $torch_version ($mode) ready in .deps/site"

# The Python environment (.deps/py) of launch/load_run.py and of the Foxglove test's
# checker (tests/foxglove_check.py): a venv of the pinned packages of
# launch/python-requirements.txt, remade only when they or the Python change. The
# modules named are the ones the two scripts import, and mcap's decompressors. It is
# made while cargo builds (a minute of pip beside a build of 12 minutes from scratch).
PYTHON="$python" "$root/launch/setup-python.sh" "$py_requirements" "$pyenv" \
  numpy pandas mcap lz4 zstandard mujoco mcap_protobuf foxglove_schemas_protobuf google.protobuf &
python_pid=$!

if [ "${NSRL_SKIP_BUILD:-0}" != 1 ]; then
  say "building release binaries"
  if ! (cd "$root" && cargo build --release --workspace --bins --quiet); then
    wait "$python_pid" || true
    die "cargo build failed (see above)"
  fi
fi
# setup-python.sh has said what failed; its exit code (2 for a usage error) is set-up's.
wait "$python_pid" || exit $?
say "Python environment for launch/load_run.py and tests/foxglove_check.py ready: .deps/py/bin/python"
}
