import os

# Two cores are shared by everything on the CI machine: keep BLAS and torch to one thread each.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
