import os
import sys

# One BLAS thread, as the CLI uses (refdop/run.py): tiny matmuls, and no collapse when
# another process shares the two cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, os.path.dirname(__file__))  # tests import their shared helpers by name
