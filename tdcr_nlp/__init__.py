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
