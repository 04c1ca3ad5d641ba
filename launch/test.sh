#!/usr/bin/env bash
# Set up (idempotent) and run the whole workspace's tests against the release build.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/launch/setup.sh"
cd "$root"
# Process-level tests start several processes at once; each must get a core's share.
exec cargo test --release --workspace --no-fail-fast "$@"
