"""Checks that Dr.Jit's LLVM backend can compile kernels before any runs.

Debian 12 ships libLLVM 14 and 15 by default; with them Dr.Jit's kernels abort
the whole process ("LLVM ERROR: Cannot select: ... fminimum"), which no Python
code can catch. So we look at the version Dr.Jit loaded and refuse early.
"""
import drjit as dr

MIN_LLVM_MAJOR = 16

_HELP = (
    "Install a newer LLVM (Debian/Ubuntu: 'apt-get install libllvm19'; `make setup` "
    "does it) or point DRJIT_LIBLLVM_PATH to libLLVM >= {0} (e.g. "
    "/usr/lib/x86_64-linux-gnu/libLLVM-19.so), or use a scalar_* or cuda_* variant."
)


class LLVMUnusableError(RuntimeError):
    """Dr.Jit's LLVM backend is missing or too old to run mi_ellipse kernels."""


def check_llvm(variant: str) -> None:
    """Raise :class:`LLVMUnusableError` if ``variant`` needs an unusable LLVM."""
    if not variant.startswith("llvm_"):
        return
    version = dr.detail.llvm_version()
    help_text = _HELP.format(MIN_LLVM_MAJOR)
    if not version or not dr.has_backend(dr.JitBackend.LLVM):
        raise LLVMUnusableError(
            f"mi_ellipse: variant '{variant}' needs Dr.Jit's LLVM backend, but no "
            f"libLLVM could be loaded. {help_text}")
    if version[0] < MIN_LLVM_MAJOR:
        raise LLVMUnusableError(
            f"mi_ellipse: Dr.Jit loaded libLLVM {'.'.join(map(str, version))}; LLVM "
            f"14/15 abort Dr.Jit kernels ('Cannot select: fminimum'). {help_text}")
