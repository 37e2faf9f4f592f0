"""tdcr_nlp: statics of tendon-driven continuum robots with lockable passive rods, in CasADi.

Pipeline (each layer imports only from earlier ones): robot description (:mod:`tdcr_nlp.robot`,
:mod:`tdcr_nlp.loading`) -> symbolic problem (:mod:`tdcr_nlp.model`) -> solvers (:mod:`tdcr_nlp.solve`)
-> analyses (:mod:`tdcr_nlp.analysis`) -> scenario I/O, plots, CLI.
"""

__version__ = "0.1.0"
