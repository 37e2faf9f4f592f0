"""Test-session settings: one BLAS thread before anything imports numpy (as ``tdcr_nlp/__init__.py`` sets for
the command line), so results computed in this process and in the study executor's worker processes are
bit-identical (a different OpenBLAS thread count changes the last bits of matrix products)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

README_FIGURES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "figures")


def pytest_addoption(parser):
    parser.addoption(
        "--readme-screenshots", action="store_true", default=False,
        help="the browser tests (tests/test_browser.py) also write the README's screenshots "
             f"{README_FIGURES}/report_page.png and explorer_page.png",
    )
