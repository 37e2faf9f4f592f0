"""tdcr_nlp: statics of tendon-driven continuum robots with lockable passive rods, in CasADi.

Pipeline (each layer imports only from earlier ones): robot description (:mod:`tdcr_nlp.robot`,
:mod:`tdcr_nlp.loading`) -> symbolic problem (:mod:`tdcr_nlp.model`) -> solvers (:mod:`tdcr_nlp.solve`)
-> analyses (:mod:`tdcr_nlp.analysis`) -> scenario I/O, plots, CLI.
"""

import os

# One BLAS thread (set before numpy is first imported; a value the user set is kept). The package's matrices are
# small (48 x 48 at 16 disks): extra BLAS threads only contend with the solver, and a different thread count
# changes the last bits of matrix products, so results would depend on where they ran (the study executor's
# workers run with one thread too).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"

# The public API, imported on first use (``import tdcr_nlp`` stays light): a five-line quick start needs only these.
_PUBLIC = {
    "Robot": "tdcr_nlp.robot",
    "RodSet": "tdcr_nlp.robot",
    "Tendon": "tdcr_nlp.robot",
    "seed_robot": "tdcr_nlp.robot",
    "Step": "tdcr_nlp.loading",
    "Environment": "tdcr_nlp.loading",
    "PointWrench": "tdcr_nlp.loading",
    "ModelOptions": "tdcr_nlp.model.problem",
    "SolverOptions": "tdcr_nlp.solve.backends",
    "run_sequence": "tdcr_nlp.analysis.sequence",
    "SequenceRunner": "tdcr_nlp.analysis.sequence",
    "compliance": "tdcr_nlp.analysis.compliance",
    "load_scenario": "tdcr_nlp.scenario",
}
__all__ = sorted(_PUBLIC) + ["__version__"]


def __getattr__(name: str):
    """``tdcr_nlp.<name>`` for the public API (PEP 562 lazy import)."""
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'tdcr_nlp' has no attribute {name!r}")
