"""The CPU instruction set torch's kernels may use, pinned so that training and inference give
the same bytes on every x86-64 CPU with AVX2.

torch picks its CPU kernels by the instruction set it finds: oneDNN's convolutions
(``ONEDNN_MAX_CPU_ISA``) and ATen's vectorised operations (``ATEN_CPU_CAPABILITY``) run AVX-512
code where the CPU has it and AVX2 code where it has not, and the two round differently. Trained
for 7 epochs, that moved a fold's corrected RMSE by 8 % between two of this project's machines
(0.0237 on one without AVX-512, 0.0219 on one with it, the same data to the byte); with both
variables set to AVX2 the AVX-512 machine gave the other's result to the last digit
(docs/reproducibility.md). :func:`pin_cpu_isa` sets them unless the user has; it must run before
torch is imported (``pipeline/__init__.py`` and the ``meshedup`` command do). Off x86, and for
CUDA, it changes nothing. ``ONEDNN_MAX_CPU_ISA=ALL ATEN_CPU_CAPABILITY=default`` in the
environment lifts the pin (faster on AVX-512 machines, other bytes).
"""

from __future__ import annotations

import os
import platform

CPU_ISA_ENV = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}
"""The variables and their pinned values (oneDNN's and ATen's spellings of AVX2)."""

_X86 = ("x86_64", "amd64", "i386", "i486", "i586", "i686", "x86")


def is_x86() -> bool:
    """True on an x86 machine (the only ones whose instruction sets are pinned here and in
    :func:`meshedup.render.gl.pin_llvmpipe_isa`)."""
    return platform.machine().lower() in _X86


def pin_cpu_isa() -> dict[str, str]:
    """Set each variable of :data:`CPU_ISA_ENV` that the user has not set, on x86 only; return the
    values in effect (empty off x86 with none set)."""
    if is_x86():
        for k, v in CPU_ISA_ENV.items():
            os.environ.setdefault(k, v)
    return {k: os.environ[k] for k in CPU_ISA_ENV if k in os.environ}
