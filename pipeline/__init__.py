"""Stage entry points (``python -m pipeline.<stage>``).

Importing this package runs before any stage module, so process-wide settings that must precede
library imports live here, once, for every stage: OpenMP threads that sleep instead of spinning
while they wait (on a shared 2-core machine spinning threads starve each other; measured 35 vs
2-5 training samples/s with another job running). It must be set before torch loads its OpenMP
runtime; an explicit setting in the environment wins.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
