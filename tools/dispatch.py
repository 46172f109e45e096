"""The CPU dispatch variants one machine can force, for golden files that must hold on any CPU.

Each variant is a set of environment variables read when numpy / OpenBLAS / OpenCV load:

- OPENBLAS_CORETYPE picks OpenBLAS's kernels (Haswell: AVX2+FMA, SandyBridge: AVX, Prescott: SSE3);
- OPENCV_CPU_DISABLE turns off OpenCV's dispatched SIMD code. OpenCV's names are AVX2 and
  SSE4.1/SSE4.2 (SSE4_1 is rejected as unknown); disabling SSE4 alone leaves AVX on, so the
  SSE4 variant disables every feature built on it as well;
- NPY_DISABLE_CPU_FEATURES turns off numpy's dispatch targets. numpy 2.4 groups AVX2 with FMA3
  into X86_V3 and silently ignores "AVX2" on its own; X86_V4 is its AVX-512 group.

``available()`` leaves out the variants whose feature this CPU does not have (disabling a
feature the CPU lacks changes nothing): the AVX-512 one on a CPU without AVX-512.
"""

from __future__ import annotations

VARIANTS: dict[str, dict[str, str]] = {
    "default": {},
    "openblas-haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "openblas-sandybridge": {"OPENBLAS_CORETYPE": "SandyBridge"},
    "openblas-prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "opencv-no-avx2": {"OPENCV_CPU_DISABLE": "AVX2"},
    "opencv-no-sse4": {"OPENCV_CPU_DISABLE": "SSE4.1,SSE4.2,POPCNT,AVX,AVX2,FMA3"},
    "numpy-no-avx2": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": "X86_V4"},
}
# what a variant needs the CPU to have for it to change anything (numpy's feature names)
NEEDS = {"numpy-no-avx512": "AVX512F", "numpy-no-avx2": "AVX2", "openblas-haswell": "AVX2",
         "opencv-no-avx2": "AVX2"}
# the environment variables a variant may set: cleared first, so the machine's own settings
# (some set OPENBLAS_CORETYPE) do not leak into the default
KEYS = ("OPENBLAS_CORETYPE", "OPENCV_CPU_DISABLE", "NPY_DISABLE_CPU_FEATURES")


def available() -> dict[str, dict[str, str]]:
    from numpy._core._multiarray_umath import __cpu_features__ as features

    return {k: v for k, v in VARIANTS.items() if k not in NEEDS or features.get(NEEDS[k])}


def environ(name: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """os.environ (or ``base``) with the dispatch keys cleared and variant ``name`` set."""
    import os

    env = {k: v for k, v in (base if base is not None else os.environ).items() if k not in KEYS}
    env.update(VARIANTS[name])
    return env


if __name__ == "__main__":
    for k, v in available().items():
        print(k, " ".join(f"{a}={b}" for a, b in v.items()))
