#!/usr/bin/env bash
# The main job: set-up (idempotent), a release build, the task's annotated reference, then every
# service of the runtime on the MuJoCo simulator (deploy/config/sim.toml, lockstep, the tracker
# following the bread and the plate, the trained policy putting the bread on the plate) for one
# episode (it ends once it has succeeded, at 30 s of simulated time at most, or after the seconds
# given), ending with the launcher's report and the simulator's episode summary; then the same
# episode with perception and control on two hosts (scripts/two_hosts.sh: two network
# namespaces, the gateways over Zenoh).
#
#   scripts/run.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release --workspace --bins
mkdir -p target/report
# The task's annotated reference (both views at the episode's start, the object points on
# them) and the cameras' calibration, as a user would make them once for a cell.
./target/release/pp-sim demos --task bread-on-plate --count 0 --seed 1 --out target/sim/reference
# A new simulated world: no Stop latched by an earlier run's arm.
rm -rf target/sim/state
./target/release/pointpolicy run \
  --config deploy/config/sim.toml \
  --duration "${1:-60}" \
  --report-json target/report/sim-pipeline.json \
  --plots target/report/plots
python3 - target/report/sim.json <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"== simulator ({s['mode']}) ==")
print(f"cycles {s['cycles']} (stalled {s['stalled_cycles']}), frames {s['frames']}, "
      f"stereo render p50 {s['stereo_render_ms']['p50']:.1f} ms p99 {s['stereo_render_ms']['p99']:.1f} ms, "
      f"sim {s['sim_s']:.1f} s in {s['wall_s']:.1f} s wall, hand travel {s['hand_travel_m']:.2f} m")
for e in s["episodes"]:
    when = f", succeeded at {e['time_to_success_s']:.1f} s" if e.get("time_to_success_s") is not None else ""
    print(f"episode {e['task']} seed {e['seed']}: success {e['success']}{when}, measure {e['measure']:.3f}, "
          f"time {e['time_s']:.1f} s, collisions {e['collisions']}")
PY
# What the recorder kept of the run (the newest file), read back with Foxglove's own reader.
latest=$(ls -t target/sim/recordings/*.mcap 2>/dev/null | head -1 || true)
if [ -n "$latest" ]; then
  echo "== recording: $latest (open it in Foxglove) =="
  .deps/mcap-venv/bin/python scripts/mcap_summary.py "$latest"
fi
# The same episode with perception and control on two hosts (two network namespaces of this
# machine, their gateways over Zenoh with TLS): every service of the runtime, the gateway too.
bash scripts/two_hosts.sh
