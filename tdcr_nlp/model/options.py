"""Model settings (:class:`ModelOptions`) and where the constant-curvature model applies (model layer).

No CasADi here: the settings key the build caches, and the scenario loaders and the model choice read them.
"""

from __future__ import annotations

from dataclasses import dataclass

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.stick_slip import FRICTION_MODELS
from tdcr_nlp.robot import Robot

LOCKING_FORMULATIONS = ("internal_moment", "rod_axial", "internal_moment_paper")
BALANCES = ("proximal", "virtual_work")
ROD_LENGTHS = ("chords", "exact")
TOLERANCE_REFERENCES = ("discretisation", "rod")  # what model: auto's tolerance is against (analysis/model_selection)


def default_rod_length(balance: str) -> str:
    """The rod lengths a balance uses unless told (docs/model.md section 6.1): ``chords`` for ``proximal``
    (docs/model.md's seed (15)), ``exact`` for ``virtual_work`` (new with it; its gaps to the Cosserat rod move by
    at most 1 um with chords, at 0.4x the cost of its locked steps: docs/benchmarks.md "Second-order PCC: the
    cost per step")."""
    return "exact" if balance == "virtual_work" else "chords"


@dataclass(frozen=True)
class ModelOptions:
    """Model settings (hashable; they key the problem cache).

    Attributes
    ----------
    locking : str
        ``internal_moment`` (default), ``rod_axial`` or ``internal_moment_paper``.
    rod_points : int
        ``w``: chords per subsegment for rod lengths (>= 1; used by ``rod_length = chords`` only).
    rod_length : str or None
        ``chords``: each rod length is a sum of ``w`` chords (docs/model.md section 6.1); ``exact``: the arc length
        of the rod's curve, integrated in closed form per arc up to a 4-point Gauss-Legendre rule in the twist
        (section 6.1; the limit of the chord sum as ``w`` grows). None (default): the balance's own,
        :func:`default_rod_length` (``chords`` for ``proximal``, ``exact`` for ``virtual_work``), resolved on
        construction (so the stored value is always one of the two; ``dataclasses.replace`` keeps it: pass
        ``rod_length=None`` with a new ``balance`` to take that balance's default).
    friction_smoothing : float
        Smoothing ``d`` [rad] of the hole angle in the capstan rule.
    arcs_per_subsegment : int
        Constant-curvature arcs per disk spacing (1: docs/model.md's PCC model; more: a finer variant).
    planar : bool
        Planar reduction for scenes symmetric about the base x-z plane (``kx`` unknowns only).
    gravity_terms, wrench_terms : bool
        Build the gravity / point-wrench terms (off for scenes without them: a smaller graph).
    constant_curvature : bool
        One curvature ``(kx, ky, eps)`` shared by every subsegment, balanced at the base only (3 unknowns):
        the constant-curvature model, which applies to an unlocked single-segment robot without gravity or
        point loads (every tendon ending at the tip).
    balance : str
        ``proximal`` (default): docs/model.md's moment balance about each arc's proximal end (first order in the
        arc length); ``virtual_work``: the principle of virtual work on the same arcs
        (:mod:`tdcr_nlp.model.virtual_work`, second order; with ``internal_moment`` the internal moments act as
        the multipliers of the locked-length rows, docs/model.md section 4.1).
    friction_model : str
        ``direction_rule`` (default): the capstan rule with one direction per tendon (docs/model.md section
        3.2); ``stick_slip``: per-hole stick or slip with memory and elastic tendons (section 3.4,
        :mod:`tdcr_nlp.model.stick_slip`; the hole unknowns follow the internal moments in ``x``).
    """

    locking: str = "internal_moment"
    rod_points: int = 10
    rod_length: str | None = None
    friction_smoothing: float = 1e-6
    arcs_per_subsegment: int = 1
    planar: bool = False
    gravity_terms: bool = True
    wrench_terms: bool = True
    constant_curvature: bool = False
    balance: str = "proximal"
    friction_model: str = "direction_rule"

    def __post_init__(self) -> None:
        if self.rod_length is None:
            object.__setattr__(self, "rod_length", default_rod_length(self.balance))
        if self.friction_model not in FRICTION_MODELS:
            raise ModelError(f"friction_model must be one of {FRICTION_MODELS}; got {self.friction_model!r}")
        if self.friction_model == "stick_slip" and (self.planar or self.constant_curvature):
            raise ModelError("friction_model stick_slip is built for the full model (not planar or constant_curvature)")
        if self.balance not in BALANCES:
            raise ModelError(f"balance must be one of {BALANCES}; got {self.balance!r}")
        if self.balance != "proximal" and self.constant_curvature:
            raise ModelError("constant_curvature uses the proximal balance")
        if self.locking not in LOCKING_FORMULATIONS:
            raise ModelError(f"locking must be one of {LOCKING_FORMULATIONS}; got {self.locking!r}")
        if self.rod_length not in ROD_LENGTHS:
            raise ModelError(f"rod_length must be one of {ROD_LENGTHS}; got {self.rod_length!r}")
        if self.rod_points < 1:
            raise ModelError(f"rod_points must be >= 1; got {self.rod_points}")
        if self.arcs_per_subsegment < 1:
            raise ModelError(f"arcs_per_subsegment must be >= 1; got {self.arcs_per_subsegment}")
        if self.planar and self.locking == "internal_moment_paper":
            raise ModelError("the planar reduction is not offered for internal_moment_paper")
        if self.constant_curvature and (self.planar or self.arcs_per_subsegment != 1):
            raise ModelError("constant_curvature excludes planar and arcs_per_subsegment > 1")


def constant_curvature_fits(robot: Robot, n_portions: int) -> bool:
    """Whether the constant-curvature model can be built: no locked portion, every tendon ending at the tip
    (then every subsegment carries the same moment when there is no gravity, load or friction)."""
    return n_portions == 0 and all(t.end_disk == robot.n_disks for t in robot.tendons)
