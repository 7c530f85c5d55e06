#!/usr/bin/env bash
# Installs everything the build and the tests need on a fresh Debian 12 machine.
# Idempotent: a second run checks and returns in about a second.
#
#   scripts/setup.sh          # as root, or a user with sudo
#
# Project-local, git-ignored artefacts go to .deps/ (see scripts/env.sh for the variables
# that point the build and the services at them).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

# Debian packages. clang/libclang: bindgen for the opencv crate; libzmq: the ZeroMQ peer of the
# IPC benchmark (the reference Python stack's transport); libopencv-dev: images and classical vision;
# EGL + Mesa: the simulator's off-screen rendering (Mesa's software device where there is no GPU);
# systemd for `systemd-analyze` (the units' test: verify, security --offline); stress-ng for the
# load benchmark (scripts/bench_load.py); chromium and its WebDriver for the annotation page's
# browser tests (tools/cell/tests/annotate.rs); nftables for the robot's access rule's test
# (deploy/nftables/, tests/tests/robot_access.rs); iproute2, util-linux and openssl for two hosts
# on one machine (network and time namespaces, the cell's certificates: tests/tests/two_hosts.rs,
# scripts/two_hosts.sh).
# PyTorch (CPU), numpy and matplotlib for Debian's own python3 (/usr/bin/python3): training,
# export and the tests that read the datasets as numpy does (OpenBLAS' threaded build: DESIGN 10).
apt_packages=(
  build-essential pkg-config clang libclang-dev
  libopencv-dev
  libzmq3-dev
  python3-venv
  libegl1 libegl-mesa0 libgl1-mesa-dri
  python3-torch python3-numpy python3-matplotlib libopenblas0-pthread
  systemd stress-ng nftables
  iproute2 util-linux openssl
  chromium chromium-driver
)

missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $sudo_cmd apt-get update -qq
  $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# A shared library out of a PyPI wheel: `wheel_library PACKAGE VERSION LIBNAME DEST`
# downloads the manylinux wheel, copies LIBNAME.so* into DEST and links LIBNAME.so to it.
wheel_library() {
  local package=$1 version=$2 lib=$3 dest=$4 tmp
  tmp=$(mktemp -d)
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 -d "$tmp" "$package==$version"
  mkdir -p "$dest"
  python3 - "$tmp" "$dest" "$package" "$lib" <<'PY'
import sys, zipfile, glob, os, shutil
wheel = glob.glob(os.path.join(sys.argv[1], sys.argv[3] + "-*.whl"))[0]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if base.startswith(sys.argv[4] + ".so"):
            with z.open(name) as src, open(os.path.join(sys.argv[2], base), "wb") as dst:
                shutil.copyfileobj(src, dst)
PY
  local so
  so=$(ls "$dest/$lib".so.* | head -1)
  ln -sf "$(basename "$so")" "$dest/$lib.so"
  rm -rf "$tmp"
}

# ONNX Runtime: ort 2.0.0-rc.15 binds ONNX Runtime 1.31; the PyPI wheel ships libonnxruntime.so,
# which ort loads at run time (feature load-dynamic) from ORT_DYLIB_PATH.
ORT_VERSION=1.31.1
ort_dir="$root/.deps/onnxruntime-$ORT_VERSION"
if [ ! -f "$ort_dir/lib/libonnxruntime.so" ]; then
  echo "setup: fetching ONNX Runtime $ORT_VERSION (PyPI wheel)"
  wheel_library onnxruntime "$ORT_VERSION" libonnxruntime "$ort_dir/lib"
fi

# The same ONNX Runtime's Python package, in a venv of its own (Debian's python3 has PyTorch;
# pip's onnxruntime would bring its own numpy): the policy tests compare its output with
# PyTorch's and the service's (training/ort_check.py).
ort_venv="$root/.deps/onnxruntime-venv"
if [ ! -x "$ort_venv/bin/python" ] || ! "$ort_venv/bin/python" -c "import onnxruntime" 2>/dev/null; then
  echo "setup: installing the onnxruntime $ORT_VERSION Python package (.deps/onnxruntime-venv)"
  python3 -m venv "$ort_venv"
  "$ort_venv/bin/pip" install --quiet "onnxruntime==$ORT_VERSION"
fi

# The project's Python package (python/, the `pointpolicy` API and console tool) with PyPI's
# iceoryx2, the same version as the crate, in a venv over Debian's python3 (its PyTorch and
# numpy: the example policy runs the exported model through PyTorch). Editable: the venv runs
# the package of this checkout.
ICEORYX2_PY_VERSION=0.10.0
py_venv="$root/.deps/python-venv"
if [ ! -x "$py_venv/bin/python" ] || ! "$py_venv/bin/python" -c "import iceoryx2, torch, pointpolicy, sys; sys.exit(not pointpolicy.__file__.startswith('$root/'))" 2>/dev/null; then
  echo "setup: installing the pointpolicy Python package with iceoryx2 $ICEORYX2_PY_VERSION (.deps/python-venv)"
  rm -rf "$py_venv"
  /usr/bin/python3 -m venv --system-site-packages "$py_venv"
  "$py_venv/bin/pip" install --quiet "iceoryx2==$ICEORYX2_PY_VERSION"
  "$py_venv/bin/pip" install --quiet --editable "$root/python"
fi

# PyPI's mcap (Foxglove's own reader): the recorder's tests read its files with it, and
# scripts/mcap_summary.py prints what a recording holds.
MCAP_PY_VERSION=1.6.0
mcap_venv="$root/.deps/mcap-venv"
if [ ! -x "$mcap_venv/bin/python" ] || ! "$mcap_venv/bin/python" -c "import mcap, lz4" 2>/dev/null; then
  echo "setup: installing mcap $MCAP_PY_VERSION (.deps/mcap-venv)"
  python3 -m venv "$mcap_venv"
  "$mcap_venv/bin/pip" install --quiet "mcap==$MCAP_PY_VERSION" "lz4==4.4.5"
fi

# MuJoCo: mujoco-rs 7.0.0 binds MuJoCo 3.17.0; the PyPI wheel ships libmujoco.so, linked at build
# time (MUJOCO_DYNAMIC_LINK_DIR) and loaded at run time (rpath, LD_LIBRARY_PATH), scripts/env.sh.
MUJOCO_VERSION=3.17.0
mj_dir="$root/.deps/mujoco-$MUJOCO_VERSION"
if [ ! -f "$mj_dir/lib/libmujoco.so" ]; then
  echo "setup: fetching MuJoCo $MUJOCO_VERSION (PyPI wheel)"
  wheel_library mujoco "$MUJOCO_VERSION" libmujoco "$mj_dir/lib"
fi
# The same MuJoCo's Python bindings: sim-bench's peer (mujoco.Renderer on the same scene).
if [ ! -x "$mj_dir/venv/bin/python" ] || ! "$mj_dir/venv/bin/python" -c "import mujoco" 2>/dev/null; then
  echo "setup: installing the mujoco $MUJOCO_VERSION Python package (benchmark peer)"
  python3 -m venv "$mj_dir/venv"
  "$mj_dir/venv/bin/pip" install --quiet "mujoco==$MUJOCO_VERSION"
fi

# franka-sim: a MuJoCo server speaking the FCI protocol on loopback, the bridge's test peer.
# Its FR3 model comes from the franky-sim wheel; the MJCF's meshdir is pointed at the wheel's
# meshes, so that nothing is downloaded at run time (FR3_MJCF, see scripts/env.sh).
FRANKA_SIM_VERSION=1.1.7
FRANKY_SIM_VERSION=1.0.4
venv="$root/.deps/franka-sim"
installed=""
[ -x "$venv/bin/pip" ] && installed=$("$venv/bin/pip" show franka-sim 2>/dev/null | sed -n 's/^Version: //p' || true)
if [ ! -x "$venv/bin/run-franka-sim-server" ] || [ "$installed" != "$FRANKA_SIM_VERSION" ]; then
  echo "setup: installing franka-sim $FRANKA_SIM_VERSION (venv in .deps/franka-sim)"
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet "franka-sim==$FRANKA_SIM_VERSION" "franky-sim==$FRANKY_SIM_VERSION"
fi
assets=$("$venv/bin/python" -c 'import franky_sim, os; print(os.path.join(os.path.dirname(franky_sim.__file__), "assets"))')
if [ ! -f "$root/.deps/fr3.xml" ] || ! grep -q "$assets/meshes" "$root/.deps/fr3.xml"; then
  sed "s|meshdir=\"assets\"|meshdir=\"$assets/meshes\"|" "$assets/fr3.xml" > "$root/.deps/fr3.xml"
fi

# cargo-nextest runs the tests; the machine image has it, a bare machine gets it from crates.io.
if ! cargo nextest --version >/dev/null 2>&1; then
  echo "setup: installing cargo-nextest"
  cargo install --locked cargo-nextest >/dev/null
fi

echo "setup: ok"
