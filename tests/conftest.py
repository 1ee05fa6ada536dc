import os

# Keep tests single-threaded per worker: pytest-xdist already uses both cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import mbrl_gym  # noqa: E402,F401  (registers the environments before any test imports gym ids)
