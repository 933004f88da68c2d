#!/usr/bin/env bash
# Builds hangar with the `cuda` feature (candle on an NVIDIA GPU) without a system CUDA
# toolkit: NVIDIA's compiler, headers and libraries come from PyPI wheels, pinned below, in
# a virtual environment of their own. A system toolkit is used instead when `nvcc` is on
# PATH or under $CUDA_HOME/bin and of a CUDA version that candle's cudarc knows.
#
#   scripts/cuda.sh check          compile gate: clippy (so a full check) of every target with
#                                  the feature, warnings denied; needs neither a GPU nor a driver
#   scripts/cuda.sh build          release binary for a GPU machine: target/cuda/release/hangar,
#                                  its CUDA libraries found through an rpath; needs the NVIDIA
#                                  driver's libcuda.so.1 (or $CUDA_LIBCUDA_DIR holding libcuda.so)
#   scripts/cuda.sh cargo ARGS...  any cargo command in that environment (add --features cuda)
#
# Environment: HANGAR_CUDA_VENV (default ~/.cache/hangar/cuda-13.4) holds the wheels, and
# HANGAR_CUDA_WHEELS=1 uses them even where a system toolkit is installed;
# CUDA_COMPUTE_CAP (e.g. 90 for H100) picks the GPU architecture when there is no nvidia-smi
# to ask (check defaults to 90); CARGO_TARGET_DIR as usual (default target/cuda, apart from
# the CPU build's target/ since every candle crate compiles differently).
set -euo pipefail
cd "$(dirname "$0")/.."

# cudarc 0.19.10 (candle 0.11's) knows CUDA up to 13.4; the toolkit's nvcc, cicc, crt and
# headers (cudart, cccl) for the kernels; cublas, curand and nvrtc are what candle links.
TOOLKIT_VERSION="13.4.1.0"
COMPILE_EXTRAS="nvcc,cudart,crt,cccl"
LINK_EXTRAS="cublas,curand,nvrtc"

die() {
    echo "error: $*" >&2
    exit 1
}

mode="${1:-}"
[ -n "$mode" ] || die "usage: scripts/cuda.sh check | build | cargo ARGS..."
shift

venv="${HANGAR_CUDA_VENV:-$HOME/.cache/hangar/cuda-13.4}"
extras="$COMPILE_EXTRAS"
[ "$mode" = check ] || extras="$COMPILE_EXTRAS,$LINK_EXTRAS"

# A system toolkit serves if cudarc knows its version (its build script refuses others).
system_nvcc() {
    local nvcc release
    [ "${HANGAR_CUDA_WHEELS:-0}" = 1 ] && return 1
    nvcc="$(command -v nvcc 2>/dev/null)" || { [ -n "${CUDA_HOME:-}" ] && [ -x "$CUDA_HOME/bin/nvcc" ] && nvcc="$CUDA_HOME/bin/nvcc"; } || return 1
    release="$("$nvcc" --version | sed -n 's/.*release \([0-9]*\.[0-9]*\).*/\1/p')"
    case "$release" in
        11.[4-8] | 12.[0-6] | 12.[89] | 13.[0-4]) echo "$nvcc" ;;
        *)
            echo "cuda.sh: $nvcc is CUDA $release, which cudarc 0.19.10 does not know (11.4-12.6, 12.8-13.4): using the wheels" >&2
            return 1
            ;;
    esac
}

# The toolkit: the system's, else the wheels (HANGAR_CUDA_WHEELS=1 forces them; installed
# once per layer, under a lock so that two builds sharing the venv do not both create it).
if nvcc_path="$(system_nvcc)"; then
    cuda_home="$(cd "$(dirname "$nvcc_path")/.." && pwd)"
    lib_dirs=("$cuda_home/lib64" "$cuda_home/lib")
    echo "cuda.sh: system toolkit $cuda_home" >&2
else
    mkdir -p "$(dirname "$venv")"
    exec 9>"$venv.lock"
    flock 9
    # One stamp per layer: `check` needs the compiler, `build` the libraries as well.
    stamp="$venv/.hangar-$TOOLKIT_VERSION-compile"
    [ "$mode" = check ] || stamp="$venv/.hangar-$TOOLKIT_VERSION-link"
    if [ ! -e "$stamp" ]; then
        echo "cuda.sh: installing cuda-toolkit[$extras]==$TOOLKIT_VERSION into $venv" >&2
        [ -x "$venv/bin/pip" ] || python3 -m venv "$venv"
        "$venv/bin/pip" install --quiet --disable-pip-version-check "cuda-toolkit[$extras]==$TOOLKIT_VERSION"
        touch "$stamp" "$venv/.hangar-$TOOLKIT_VERSION-compile"
    fi
    flock -u 9
    cuda_home="$("$venv/bin/python" -c 'import nvidia, os; print(os.path.join(nvidia.__path__[0], "cu13"))')"
    [ -x "$cuda_home/bin/nvcc" ] || die "no nvcc in $cuda_home/bin after installing cuda-toolkit $TOOLKIT_VERSION"
    lib_dirs=("$cuda_home/lib")
fi
export CUDA_HOME="$cuda_home" PATH="$cuda_home/bin:$PATH"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target/cuda}"

if ! command -v nvidia-smi >/dev/null 2>&1 && [ -z "${CUDA_COMPUTE_CAP:-}" ]; then
    [ "$mode" = check ] || die "no nvidia-smi to ask for the GPU's architecture: set CUDA_COMPUTE_CAP (e.g. 90 for H100, 80 for A100)"
    export CUDA_COMPUTE_CAP=90
fi

# The linker wants unversioned names (libcublas.so); the wheels ship libcublas.so.13 only.
# A folder of links gives it those, and libcuda.so from the driver (or a toolkit stub).
link_dir() {
    local dir="$CARGO_TARGET_DIR/cuda-link" lib found d
    mkdir -p "$dir"
    for lib in cudart cublas cublasLt curand nvrtc; do
        found=""
        for d in "${lib_dirs[@]}"; do
            found="$(ls "$d"/lib$lib.so "$d"/lib$lib.so.[0-9]* 2>/dev/null | head -n1 || true)"
            [ -n "$found" ] && break
        done
        [ -n "$found" ] || die "lib$lib.so is not in ${lib_dirs[*]}"
        ln -sf "$found" "$dir/lib$lib.so"
    done
    found=""
    for d in ${CUDA_LIBCUDA_DIR:-} "${lib_dirs[@]/%//stubs}" /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib/wsl/lib; do
        found="$(ls "$d"/libcuda.so "$d"/libcuda.so.1 2>/dev/null | head -n1 || true)"
        [ -n "$found" ] && break
    done
    [ -n "$found" ] || die "the NVIDIA driver's libcuda.so.1 is not on this machine: build where the driver is installed (the GPU machine), set CUDA_LIBCUDA_DIR, or run \`scripts/cuda.sh check\` for the compile gate alone"
    ln -sf "$found" "$dir/libcuda.so"
    echo "$dir"
}

case "$mode" in
    check)
        cargo clippy --locked --features cuda --all-targets -- -D warnings
        echo "cuda.sh: the cuda feature compiles (check + clippy); nothing was run on a GPU" >&2
        ;;
    build)
        dir="$(link_dir)"
        # The rpath lets the binary find the wheels' libraries without LD_LIBRARY_PATH.
        rpath=""
        for d in "${lib_dirs[@]}"; do rpath="$rpath -C link-arg=-Wl,-rpath,$d"; done
        export LIBRARY_PATH="$dir${LIBRARY_PATH:+:$LIBRARY_PATH}"
        export RUSTFLAGS="${RUSTFLAGS:-}$rpath"
        cargo build --locked --release --features cuda --bin hangar "$@"
        echo "cuda.sh: built $CARGO_TARGET_DIR/release/hangar (try: hangar bench train --device cuda)" >&2
        ;;
    cargo)
        # Linking needs libcuda; a `cargo check` does not, so a missing driver is no error here.
        if dir="$(link_dir 2>/dev/null)"; then export LIBRARY_PATH="$dir${LIBRARY_PATH:+:$LIBRARY_PATH}"; fi
        cargo "$@"
        ;;
    *) die "unknown mode \`$mode\`: check, build or cargo" ;;
esac
