# Sourced by the project's scripts: points the build and the services at .deps/.
_pp_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export ORT_DYLIB_PATH="$(ls -d "$_pp_root"/.deps/onnxruntime-*/lib/libonnxruntime.so 2>/dev/null | head -1)"
unset _pp_root
