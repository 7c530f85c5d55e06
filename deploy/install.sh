#!/usr/bin/env bash
# Installs the Point Policy services on a robot PC: binaries, the service user, the units, the
# configuration (kept if one exists). Run from a checkout after `cargo build --release`.
#
#   sudo deploy/install.sh            then   sudo systemctl enable --now pointpolicy.target
#
# On a cell of several hosts ([hosts.<name>] in the configuration), name this one:
#   sudo deploy/install.sh --host control
# which writes /etc/pointpolicy/host.env (the units' POINTPOLICY_HOST) and lets the gateway's
# unit reach the other hosts' addresses only. Copy /etc/pointpolicy/keys from the first host to
# the others: the cell signs with one set of keys.
set -euo pipefail
host=""
if [ "${1:-}" = "--host" ]; then host="${2:?--host needs a name}"; fi
cd "$(dirname "$0")/.."
[ "$(id -u)" -eq 0 ] || { echo "install.sh: run as root" >&2; exit 1; }
for s in camera tracker policy controller franka-bridge watchdog recorder gateway; do
  install -m 0755 "target/release/pp-$s" /usr/local/bin/
done
install -m 0755 target/release/pointpolicy /usr/local/bin/
# The cell's set-up tools (calibration, annotation), run by a person, not by the target.
for t in calibrate annotate; do
  install -m 0755 "target/release/pp-$t" /usr/local/bin/
done
# ONNX Runtime for the units' ORT_DYLIB_PATH (scripts/setup.sh fetched it into .deps/).
ort_lib="$(ls -d .deps/onnxruntime-*/lib/libonnxruntime.so 2>/dev/null | head -1)"
[ -n "$ort_lib" ] || { echo "install.sh: no ONNX Runtime in .deps/: run scripts/setup.sh first" >&2; exit 1; }
install -d -m 0755 /usr/local/lib/pointpolicy
install -m 0644 "$(readlink -f "$ort_lib")" /usr/local/lib/pointpolicy/libonnxruntime.so
id pointpolicy >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin pointpolicy
# /dev/cpu_dma_latency for the services' group.
install -m 0644 deploy/udev/60-pointpolicy.rules /etc/udev/rules.d/
udevadm control --reload-rules 2>/dev/null && udevadm trigger --sysname-match=cpu_dma_latency 2>/dev/null || true
install -d -m 0755 /etc/pointpolicy
[ -f /etc/pointpolicy/pointpolicy.toml ] || install -m 0644 deploy/config/pointpolicy.toml /etc/pointpolicy/
# The services' keys (each signs its heartbeats; the watchdog's verdicts and the controller's
# commands move the arm), root's alone; the units hand each to the services that sign or verify
# with it.
install -d -m 0700 /etc/pointpolicy/keys
for k in camera tracker policy controller franka-bridge watchdog recorder gateway; do
  [ -f "/etc/pointpolicy/keys/$k.key" ] || (umask 077; head -c 32 /dev/urandom > "/etc/pointpolicy/keys/$k.key")
done
# The Stop latch's first record ("never latched"), in the folder systemd's StateDirectory= gives
# the services, written as their user: without it every service starts in Stop. A record that
# exists is kept (a latched Stop survives a reinstall).
install -d -o pointpolicy -g pointpolicy -m 0700 /var/lib/pointpolicy
runuser -u pointpolicy -- env STATE_DIRECTORY=/var/lib/pointpolicy \
  /usr/local/bin/pointpolicy init --config /etc/pointpolicy/pointpolicy.toml
install -m 0644 deploy/systemd/pointpolicy@.service deploy/systemd/pointpolicy.target /etc/systemd/system/
# Each service's drop-ins (what the hardened template takes away that it needs).
for d in deploy/systemd/pointpolicy@*.service.d; do
  install -d "/etc/systemd/system/$(basename "$d")"
  install -m 0644 "$d"/*.conf "/etc/systemd/system/$(basename "$d")/"
done
# The robot's address, from the configuration: the only one the bridge's unit may reach, and
# the one only the services' user may reach (deploy/nftables/robot-access.nft).
robot_hosts=$(python3 - /etc/pointpolicy/pointpolicy.toml <<'PY'
import ipaddress, sys, tomllib
fci = tomllib.load(open(sys.argv[1], "rb")).get("franka-bridge", {}).get("fci", {})
hosts = {fci.get("host", "172.16.0.2"), fci.get("hand", {}).get("host", fci.get("host", "172.16.0.2"))}
for h in sorted(hosts):
    try:
        ipaddress.IPv4Address(h)
    except ValueError:
        sys.exit(f"install.sh: /etc/pointpolicy/pointpolicy.toml: franka-bridge.fci host {h!r}: expected an IPv4 address")
print(" ".join(sorted(hosts)))
PY
)
{ echo "# Written by deploy/install.sh from /etc/pointpolicy/pointpolicy.toml ([franka-bridge.fci] host)."
  echo "[Service]"; echo "IPAddressAllow="; echo "IPAddressAllow=$robot_hosts"; } \
  > /etc/systemd/system/pointpolicy@franka-bridge.service.d/robot-address.conf
robot_set="{ $(echo "$robot_hosts" | sed 's/ /, /g') }"
sed "s|^define robot = .*|define robot = $robot_set|" deploy/nftables/robot-access.nft \
  > /etc/pointpolicy/robot-access.nft
if command -v nft >/dev/null; then
  nft -f /etc/pointpolicy/robot-access.nft
  echo "loaded /etc/pointpolicy/robot-access.nft; include it from /etc/nftables.conf to keep it across boots"
else
  echo "install.sh: nft not found: install nftables and load /etc/pointpolicy/robot-access.nft" >&2
fi
# This host of a cell, and the addresses of the others: the only ones its gateway may reach.
if [ -n "$host" ]; then
  peers=$(python3 - /etc/pointpolicy/pointpolicy.toml "$host" <<'PY'
import sys, tomllib
hosts = tomllib.load(open(sys.argv[1], "rb")).get("hosts", {})
if sys.argv[2] not in hosts:
    sys.exit(f"install.sh: /etc/pointpolicy/pointpolicy.toml: hosts.{sys.argv[2]}: no such host (hosts: {', '.join(hosts) or 'none'})")
print(" ".join(h["address"].rsplit(":", 1)[0].strip("[]") for n, h in hosts.items() if n != sys.argv[2]))
PY
)
  echo "POINTPOLICY_HOST=$host" > /etc/pointpolicy/host.env
  { echo "# Written by deploy/install.sh from /etc/pointpolicy/pointpolicy.toml ([hosts.<name>] address)."
    echo "[Service]"; echo "IPAddressAllow="; echo "IPAddressAllow=$peers"; } \
    > /etc/systemd/system/pointpolicy@gateway.service.d/peers.conf
fi
systemctl daemon-reload
echo "installed; start with: systemctl enable --now pointpolicy.target"
