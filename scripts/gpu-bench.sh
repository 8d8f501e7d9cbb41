#!/usr/bin/env bash
# GPU benchmark: env steps/s at N = 160, 4096, 65536 and 1,048,576 and PPO training samples/s
# for one agent and a population of 32, each beside the CPU backend's figure measured in the
# same run, with the adapter and driver used (`flyby bench gpu`).
#
#   scripts/gpu-bench.sh                      build in release here, then run
#   scripts/gpu-bench.sh --pack DIR           build, copy the binary and this machine's Vulkan
#                                             loader into DIR (carry DIR to a GPU machine)
#   scripts/gpu-bench.sh --prebuilt DIR       run DIR/flyby with DIR/lib on the loader path: for a
#                                             GPU machine without Rust or a Vulkan loader
#   ... -- FLAGS                              passed to `flyby bench gpu` (e.g. --json,
#                                             --gpu-adapter lavapipe, --seconds 1)
#
# On a machine whose NVIDIA driver ships the Vulkan ICD library but no ICD manifest, a
# manifest is written to a temporary folder and used (VK_DRIVER_FILES).
set -euo pipefail
cd "$(dirname "$0")/.."

mode=build
dir=""
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --prebuilt) mode=prebuilt; dir="${2:?--prebuilt needs a folder}"; shift 2 ;;
    --pack) mode=pack; dir="${2:?--pack needs a folder}"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    *) echo "gpu-bench.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
  esac
done

vulkan_loader() {
  # the system's libvulkan.so.1, resolved to its file
  local p
  p="$(ldconfig -p 2>/dev/null | awk '/libvulkan\.so\.1 /{print $NF; exit}')"
  if [ -n "$p" ]; then readlink -f "$p"; fi
}

case "$mode" in
  build|pack)
    command -v cargo >/dev/null || { echo "gpu-bench.sh: cargo not found; use --prebuilt DIR" >&2; exit 1; }
    cargo build --release --locked -p flyby-cli --bin flyby
    bin="${CARGO_TARGET_DIR:-target}/release/flyby"
    if [ "$mode" = pack ]; then
      mkdir -p "$dir/lib"
      cp "$bin" "$dir/flyby"
      loader="$(vulkan_loader)"
      if [ -n "$loader" ]; then
        cp "$loader" "$dir/lib/libvulkan.so.1"
      else
        echo "gpu-bench.sh: no Vulkan loader on this machine to pack (apt-get install libvulkan1)" >&2
      fi
      cp "$0" "$dir/gpu-bench.sh"
      echo "packed $dir: flyby, lib/libvulkan.so.1, gpu-bench.sh; run: $dir/gpu-bench.sh --prebuilt $dir"
      exit 0
    fi
    ;;
  prebuilt)
    bin="$dir/flyby"
    [ -x "$bin" ] || { echo "gpu-bench.sh: $bin is not an executable flyby binary" >&2; exit 1; }
    if [ -d "$dir/lib" ]; then
      export LD_LIBRARY_PATH="$dir/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    fi
    ;;
esac

# An NVIDIA driver without an ICD manifest (containers often mount only the libraries).
have_icd=false
for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
  if ls "$d"/*.json >/dev/null 2>&1; then have_icd=true; fi
done
if ! $have_icd || ! ls /usr/share/vulkan/icd.d/nvidia*.json /etc/vulkan/icd.d/nvidia*.json >/dev/null 2>&1; then
  nv="$(ldconfig -p 2>/dev/null | awk '/libGLX_nvidia\.so\.0 /{print $NF; exit}')"
  if [ -n "$nv" ]; then
    tmp="$(mktemp -d)"
    trap 'rm -rf "$tmp"' EXIT
    cat >"$tmp/nvidia_icd.json" <<EOF
{"file_format_version": "1.0.0", "ICD": {"library_path": "$nv", "api_version": "1.3.0"}}
EOF
    export VK_DRIVER_FILES="$tmp/nvidia_icd.json${VK_DRIVER_FILES:+:$VK_DRIVER_FILES}"
    echo "gpu-bench.sh: using an NVIDIA ICD manifest for $nv" >&2
  fi
fi

if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader >&2 || true
fi
status=0
"$bin" bench gpu "${extra[@]}" || status=$?
exit "$status"
