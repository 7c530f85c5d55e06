# Sourced by the project's scripts: points the build and the services at .deps/.
_pp_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export ORT_DYLIB_PATH="$(ls -d "$_pp_root"/.deps/onnxruntime-*/lib/libonnxruntime.so 2>/dev/null | head -1)"
# ONNX Runtime's Python package (the policy tests' second peer) and Debian's python3 with
# PyTorch (training and export).
export ORT_PYTHON="$_pp_root/.deps/onnxruntime-venv/bin/python"
export TORCH_PYTHON=/usr/bin/python3
# franka-sim, the FCI peer of the bridge's tests, and the FR3 model it simulates.
export FRANKA_SIM="$_pp_root/.deps/franka-sim/bin/run-franka-sim-server"
export FR3_MJCF="$_pp_root/.deps/fr3.xml"
# MuJoCo for the simulator: linked at build time, loaded at run time; EGL renders off-screen.
_pp_mj="$(ls -d "$_pp_root"/.deps/mujoco-*/lib 2>/dev/null | head -1)"
export MUJOCO_DYNAMIC_LINK_DIR="$_pp_mj"
case ":${LD_LIBRARY_PATH:-}:" in *":$_pp_mj:"*) ;; *) export LD_LIBRARY_PATH="$_pp_mj${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;; esac
export MUJOCO_GL="${MUJOCO_GL:-egl}"
# MuJoCo's own Python bindings, same version: the simulator benchmark's peer.
export MUJOCO_PYTHON="$(ls -d "$_pp_root"/.deps/mujoco-*/venv/bin/python 2>/dev/null | head -1)"
# The project's Python package (python/) with iceoryx2: the Python policy backend and its tests.
export POINTPOLICY_PYTHON="$_pp_root/.deps/python-venv/bin/python"
unset _pp_root _pp_mj
