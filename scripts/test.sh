#!/usr/bin/env bash
# Runs the whole test suite: installs what the build needs (scripts/setup.sh, quick when
# done), then `cargo test --workspace`. Extra arguments go to cargo test.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
cargo test --workspace --locked "$@"
