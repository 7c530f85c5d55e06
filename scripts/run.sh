#!/usr/bin/env bash
# The main job: set-up (idempotent), a release build, then every service of the runtime on the
# skeleton deployment for 20 s (or the seconds given), ending with the report.
#
#   scripts/run.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release --workspace --bins
mkdir -p target/report
exec ./target/release/pointpolicy run \
  --config deploy/config/skeleton.toml \
  --duration "${1:-20}" \
  --report-json target/report/skeleton.json
