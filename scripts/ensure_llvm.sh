#!/bin/sh
# Make sure Dr.Jit's LLVM backend finds a libLLVM that can compile its kernels.
# Debian 12's default LLVM 14/15 abort with "Cannot select: ... fminimum";
# LLVM >= 16 works (19 is what we test with).
PY=${1:-python3}
major=$("$PY" -c "import drjit as dr; v = dr.detail.llvm_version(); print(v[0] if v else 0)" 2>/dev/null || echo 0)
if [ "${major:-0}" -ge 16 ]; then
    exit 0
fi
echo "ensure_llvm: Dr.Jit found libLLVM ${major} (need >= 16); installing libllvm19" >&2
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq libllvm19 >/dev/null
elif command -v apt-get >/dev/null 2>&1 && command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq && sudo apt-get install -y -qq libllvm19 >/dev/null
else
    echo "ensure_llvm: please install LLVM >= 16 (e.g. 'apt-get install libllvm19') and set DRJIT_LIBLLVM_PATH to it" >&2
    exit 1
fi
major=$("$PY" -c "import drjit as dr; v = dr.detail.llvm_version(); print(v[0] if v else 0)" 2>/dev/null || echo 0)
if [ "${major:-0}" -lt 16 ]; then
    echo "ensure_llvm: Dr.Jit still finds libLLVM ${major}; set DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so" >&2
    exit 1
fi
