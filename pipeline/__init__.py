"""Stage entry points (``python -m pipeline.<stage>``).

Importing this package runs before any stage module, so process-wide settings that must precede
library imports live here, once, for every stage: OpenMP threads that sleep instead of spinning
while they wait (on a shared 2-core machine spinning threads starve each other; measured 35 vs
2-5 training samples/s with another job running). It must be set before torch loads its OpenMP
runtime; an explicit setting in the environment wins. And the CPU instruction set of torch's
kernels, pinned to AVX2 on x86 (meshedup.core.isa), so that a stage's trained models and scores
are the same bytes on CPUs with and without AVX-512.
"""

import os

from meshedup.core.isa import pin_cpu_isa

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
pin_cpu_isa()
