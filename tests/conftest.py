"""Test-session settings: one BLAS thread before anything imports numpy (as ``tdcr_nlp/__init__.py`` sets for
the command line), so results computed in this process and in the study executor's worker processes are
bit-identical (a different OpenBLAS thread count changes the last bits of matrix products); no background
compiles."""

import os

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# no test's `tdcr-nlp solve` starts compiling its cores in the background (tests/test_compiled.py turns it on
# where it tests that)
os.environ.setdefault("TDCR_NLP_BACKGROUND_COMPILE", "0")

README_FIGURES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "figures")


def pytest_addoption(parser):
    parser.addoption(
        "--readme-screenshots", action="store_true", default=False,
        help="the browser tests (tests/test_browser.py) also write the README's screenshots "
             f"{README_FIGURES}/report_page.png and explorer_page.png",
    )


@pytest.fixture(autouse=True)
def no_build_store_left_behind():
    """Undo, after each test, the process-wide build-cache settings that ``tdcr_nlp.cli.main`` makes when a test
    runs a command in this process (``set_build_cache`` of ``$TDCR_NLP_CACHE``, ``--no-cache``'s
    ``set_disabled``): otherwise every later test on that worker saves each model it builds to that folder
    (compressed, about 0.4 s per 16-disk core: 10 s of one measured run, docs/benchmarks.md "Default test suite
    time, session 2"), and what a test does depends on which tests ran before it."""
    yield
    from tdcr_nlp.solve import disk_cache

    if disk_cache.build_cache_directory() is not None:
        disk_cache.set_build_cache(None)
    disk_cache.set_disabled(False)
