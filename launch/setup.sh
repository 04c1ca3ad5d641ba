#!/usr/bin/env bash
# One-time set-up: fetch MuJoCo and libtorch from PyPI into .deps/ (git-ignored),
# check them, and build the release binaries. Idempotent: a second run downloads
# nothing and only lets cargo confirm the build is fresh.
#
#   NSRL_TORCH=cpu  (default) slim install: torch without its CUDA packages,
#                   plus the two small CUDA runtime wheels libtorch_cpu.so needs.
#   NSRL_TORCH=cuda full install with every nvidia package (~4.7 GB), for a GPU.
#   NSRL_SKIP_BUILD=1  fetch and check only.
set -euo pipefail

MUJOCO_VERSION=3.17.0
TORCH_VERSION=2.13.0
CUDA_RUNTIME_VERSION=13.0.96
CUDA_CUPTI_VERSION=13.0.85

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
wheels="$deps/wheels"
site="$deps/site"
mode=${NSRL_TORCH:-cpu}
python=${PYTHON:-python3}

say() { printf 'setup: %s\n' "$*" >&2; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

case "$mode" in
  cpu|cuda) ;;
  *) die "NSRL_TORCH must be 'cpu' or 'cuda', got '$mode'" ;;
esac
command -v "$python" >/dev/null || die "$python not found: install Python 3 with pip"
"$python" -m pip --version >/dev/null 2>&1 || die "pip not found for $python: install it (python3 -m ensurepip)"
command -v cargo >/dev/null || die "cargo not found: install Rust (https://rustup.rs)"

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
    "$python" -m pip download --quiet --no-deps --only-binary=:all: --dest "$wheels" "$spec" >&2 \
      || die "could not download $spec from PyPI. Check that pypi.org (or your PIP_INDEX_URL) is reachable, then run launch/setup.sh again; wheels already fetched are kept in $wheels."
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

if [ "${NSRL_SKIP_BUILD:-0}" != 1 ]; then
  say "building release binaries"
  (cd "$root" && cargo build --release --workspace --bins --quiet) || die "cargo build failed (see above)"
fi
"$root/launch/setup-python.sh" "$root/launch/requirements-foxglove.txt" "$deps/py-foxglove"
