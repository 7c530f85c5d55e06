#!/usr/bin/env bash
# The datasets of the three simulator tasks: 25 scripted human demonstrations each (`pp-sim
# demos`, its default count; demo seeds 1001-1025, reference seed 1000), processed by
# `pp-demos` with the simulator deployment's tracker settings into datasets/<task>.npz, then
# judged against the simulator's ground truth and plotted (target/datasets/plots/<task>/).
#
#   scripts/make_datasets.sh [COUNT]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release -p pp_sim -p pp_demos --bins
count="${1:-25}"
demos=target/sim/demos
for task in close_drawer bread_on_plate bottle_upright; do
  ./target/release/pp-sim demos --task "${task//_/-}" --count "$count" --seed 1000 --out "$demos" >/dev/null
  ./target/release/pp-demos process "$demos/$task" --out "datasets/$task.npz" --config deploy/config/sim.toml
  ./target/release/pp-demos judge "datasets/$task.npz"
  ./target/release/pp-demos inspect "datasets/$task.npz" --plots "target/datasets/plots/$task" >/dev/null
done
