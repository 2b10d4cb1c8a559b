"""Command-line studies: `python -m studies.<name>`."""

import os

# One BLAS/OpenMP thread: the KKT systems are small, and on a 2-core machine the threads of
# MUMPS's BLAS spin more than they help (measured: twice the solve time), and their
# reductions make the last digits depend on the scheduling. Set before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
