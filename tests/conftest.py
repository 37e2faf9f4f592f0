"""Test-session settings: one BLAS thread before anything imports numpy (as ``tdcr_nlp/__init__.py`` sets for
the command line), so results computed in this process and in the study executor's worker processes are
bit-identical (a different OpenBLAS thread count changes the last bits of matrix products)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
