#!/usr/bin/env bash
# The simulator's episode on two hosts: perception (simulator, camera, tracker) and control
# (policy, controller, watchdog, bridge), each with its own iceoryx2 root, /dev/shm and clock,
# their gateways linked over Zenoh with TLS and mutual authentication. The two hosts are two
# network namespaces of this machine on a veth pair (10.77.0.1 and 10.77.0.2, nothing else);
# the perception host's CLOCK_MONOTONIC runs 1000 s ahead (a time namespace), as a second
# machine's would. Needs root (namespaces); the release build and the simulator's reference
# that scripts/run.sh makes first. Ends with both hosts' reports and the gateways' figures.
#
#   scripts/two_hosts.sh            (scripts/run.sh runs it after the one-host episode)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "$(id -u)" -ne 0 ] || ! ip netns add pp-probe-$$ 2>/dev/null; then
  echo "== two hosts: not run (network namespaces need root and iproute2) =="
  exit 0
fi
ip netns del pp-probe-$$
out=target/two-hosts
rm -rf "$out"; mkdir -p "$out/certs"
ns=(pp-perception pp-control); addr=(10.77.0.1 10.77.0.2); names=(perception control)
cleanup() { for n in "${ns[@]}"; do ip netns del "$n" 2>/dev/null || true; done; }
trap cleanup EXIT
cleanup
for n in "${ns[@]}"; do ip netns add "$n"; ip -n "$n" link set lo up; done
ip link add pp-veth-p netns pp-perception type veth peer name pp-veth-c netns pp-control
ip -n pp-perception addr add 10.77.0.1/30 dev pp-veth-p; ip -n pp-perception link set pp-veth-p up
ip -n pp-control addr add 10.77.0.2/30 dev pp-veth-c; ip -n pp-control link set pp-veth-c up

# The cell's certificates: a CA, and one per host (its name as common name, its address as
# subject alternative name), as README "Two hosts" makes them.
(
  cd "$out/certs"
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout ca.key -out ca.pem \
    -days 30 -subj /CN=cell-ca 2>/dev/null
  for i in 0 1; do
    h=${names[$i]}
    printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=IP:%s\n' \
      "${addr[$i]}" > "$h.ext"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$h.key" -out "$h.csr" \
      -subj "/CN=$h" 2>/dev/null
    openssl x509 -req -in "$h.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$h.pem" -days 30 \
      -extfile "$h.ext" 2>/dev/null
  done
)

# deploy/config/sim.toml as a cell of two hosts: the hosts, the gateway, the cell's keys, and
# the watchdog judging the remote services and its own host's gateway.
root=$(pwd)
python3 - "$root" "$out" <<'PY'
import os, re, sys
root, out = sys.argv[1], os.path.abspath(sys.argv[2])
text = open(os.path.join(root, "deploy/config/sim.toml")).read()
text = text.replace('state_dir = "target/sim/state"\n', f'key_dir = "{out}/keys"\n', 1)
text = re.sub(r'(\[watchdog\]\nservices = \[)([^\]]*)\]', r'\1\2, "gateway"]', text, count=1)
text = text.replace('summary_path = "target/report/sim.json"', f'summary_path = "{out}/sim.json"')
hosts = {"perception": ("10.77.0.1", '"sim", "camera", "tracker"'),
         "control": ("10.77.0.2", '"watchdog", "franka-bridge", "controller", "policy"')}
text += f'\n[gateway]\nca_certificate = "{out}/certs/ca.pem"\nsummary_path = "{out}/gateway-{{host}}.json"\n'
for name, (address, services) in hosts.items():
    for d in ("iox", "shm"):
        os.makedirs(f"{out}/{name}-{d}", mode=0o700, exist_ok=True)
    text += (f'\n[hosts.{name}]\nservices = [{services}]\naddress = "{address}:7447"\n'
             f'iceoryx2_root = "{out}/{name}-iox"\nshm_dir = "{out}/{name}-shm"\n'
             f'state_dir = "{out}/{name}-state"\n'
             f'certificate = "{out}/certs/{name}.pem"\nprivate_key = "{out}/certs/{name}.key"\n')
open(f"{out}/cell.toml", "w").write(text)
PY

echo "== two hosts: perception (sim, camera, tracker; clock +1000 s) and control (policy, controller, watchdog, bridge) =="
ip netns exec pp-control ./target/release/pointpolicy --host control run --config "$out/cell.toml" \
  --duration 60 --report-json "$out/control.json" > "$out/control.log" 2>&1 &
control=$!
ip netns exec pp-perception unshare --time --fork --kill-child=SIGTERM --monotonic 1000 \
  ./target/release/pointpolicy --host perception run --config "$out/cell.toml" --duration 60 \
  --report-json "$out/perception.json" > "$out/perception.log" 2>&1 || true
kill -TERM "$control" 2>/dev/null || true
wait "$control" || true
echo "-- control host (logs: $out/control.log) --"
sed -n '/== pointpolicy report/,$p' "$out/control.log"
echo "-- perception host (logs: $out/perception.log) --"
sed -n '/== pointpolicy report/,/^cycles/p' "$out/perception.log"
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
s = json.load(open(f"{out}/sim.json"))
for e in s["episodes"]:
    print(f"episode {e['task']} seed {e['seed']}: success {e['success']}, measure {e['measure']:.3f}")
for host in ("perception", "control"):
    g = json.load(open(f"{out}/gateway-{host}.json"))
    p = g["peers"][0]
    if p["clock_offset_ns"] is None:
        print(f"gateway {host}: never heard {p['host']}'s clock")
        continue
    print(f"gateway {host}: {p['host']}'s clock {p['clock_offset_ns'] / 1e9:+.6f} s "
          f"(+/- {p['clock_uncertainty_ns'] / 1e3:.0f} us, {p['clock_samples']} samples); sent {g['sent']}")
    for r in g["inbound"]:
        h = r["hop_ms"]
        print(f"  from {r['from']:<10} {r['topic']:<16} published {r['published']:>6}  "
              f"one hop p50 {h['p50']:.3f} ms p99 {h['p99']:.3f} ms")
PY
