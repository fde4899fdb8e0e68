import os
import sys

# One BLAS thread, as the CLI uses (refdop/run.py): tiny matmuls, and no collapse when
# another process shares the two cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, os.path.dirname(__file__))  # tests import their shared helpers by name

# Reproducible property tests: the same examples on every run and every machine.
from hypothesis import settings  # noqa: E402

settings.register_profile("refdop", derandomize=True, deadline=None, database=None)
settings.load_profile("refdop")
