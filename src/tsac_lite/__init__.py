"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3."""

import os as _os

# OpenMP threads that wait for work sleep instead of spinning. With spinning (libgomp's default), two trainings on
# the same cores slowed each other 20-30x; sleeping costs a lone run nothing measurable (benchmarks/throughput.py).
# It must be set before torch loads its OpenMP runtime, so it takes effect when tsac_lite is imported before torch;
# an OMP_WAIT_POLICY already set is left as it is.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
