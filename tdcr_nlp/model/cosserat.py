"""A Cosserat-rod reference model of the locked TDCR (Rucker & Webster 2011 with the discrete-disk tendon routing
of docs/model.md section 3; locked rods as ``rod_axial``): its options, lock layouts and the problem view of a cached
symbolic core. The equations and their construction are :mod:`tdcr_nlp.model.cosserat_build`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.cosserat_build import (FUNCTION_NAMES, STATE_SIZE, CosseratCore,  # noqa: F401 (part of this API)
                                           build_cosserat_core, gauss_legendre_collocation)
from tdcr_nlp.model.layout import check_layout, layout_masks, locked_portions, span_lengths  # noqa: F401
from tdcr_nlp.model.parameters import pack_parameters
from tdcr_nlp.model.problem import CoreView, geometry_key
from tdcr_nlp.robot import Robot

SCHEMES = ("rk4", "collocation")


# ----------------------------------------------------------------------------------------- options
@dataclass(frozen=True)
class CosseratOptions:
    """Settings of the Cosserat model and its solve (hashable).

    Attributes
    ----------
    intervals_per_subsegment : int
        ``N``: integration intervals between two disks (>= 1).
    scheme : str
        ``rk4`` (multiple shooting) or ``collocation`` (Gauss-Legendre).
    collocation_degree : int
        ``d`` for ``collocation`` (order ``2 d``).
    rod_curvature_factor : bool
        Include the rods' ``1 / (1 - r_b kappa cos)`` stiffness factor of docs/model.md section 4.
    constitutive_newton_steps : int
        Symbolic Newton steps of the curvature inversion when the factor is on.
    tolerance : float
        Max-norm of the dimensionless residual for success.
    max_iterations : int
        Newton iterations per attempt of the direct solve.
    continuation_iterations : int
        Newton iterations per attempt of a continuation substep.
    fallback : tuple of str
        Fallback methods of the SolverChain after full-step and line-searched Newton
        (``least_squares`` is dense: avoid it on fine grids).
    first_load_step : float
        First continuation increment (fraction of the load change).
    min_load_step : float
        Smallest continuation increment before giving up.
    """

    intervals_per_subsegment: int = 4
    scheme: str = "rk4"
    collocation_degree: int = 3
    rod_curvature_factor: bool = True
    constitutive_newton_steps: int = 3
    tolerance: float = 1e-10
    max_iterations: int = 30
    continuation_iterations: int = 12
    fallback: tuple[str, ...] = ()
    first_load_step: float = 0.25
    min_load_step: float = 1.0 / 1024

    def __post_init__(self) -> None:
        if self.intervals_per_subsegment < 1:
            raise ModelError(f"intervals_per_subsegment must be >= 1; got {self.intervals_per_subsegment}")
        if self.scheme not in SCHEMES:
            raise ModelError(f"scheme must be one of {SCHEMES}; got {self.scheme!r}")
        if self.collocation_degree < 1:
            raise ModelError(f"collocation_degree must be >= 1; got {self.collocation_degree}")
        if self.constitutive_newton_steps < 1:
            raise ModelError("constitutive_newton_steps must be >= 1")

    @property
    def model_key(self) -> tuple:
        """The settings the symbolic build depends on."""
        degree = self.collocation_degree if self.scheme == "collocation" else 0
        steps = self.constitutive_newton_steps if self.rod_curvature_factor else 0
        return (self.intervals_per_subsegment, self.scheme, degree, self.rod_curvature_factor, steps)

    @property
    def order(self) -> int:
        """Convergence order of the disk states in ``h``."""
        return 4 if self.scheme == "rk4" else 2 * self.collocation_degree


@dataclass(frozen=True)
class LockedRods:
    """Engaged locks and the locked lengths of the portions they bound (``rod_axial``, docs/model.md section 6).

    Attributes
    ----------
    layout : tuple of int
        Engaged lock disks (sorted); consecutive pairs are the locked portions.
    lengths : ndarray, shape (d, n_b)
        ``ell*`` [m] of every rod of each portion.
    """

    layout: tuple[int, ...]
    lengths: np.ndarray = field(repr=False)

    @property
    def portions(self) -> tuple[tuple[int, int], ...]:
        """Consecutive pairs ``(first, last)`` of the lock layout."""
        return locked_portions(self.layout)


@dataclass(frozen=True, eq=False)
class CosseratProblem(CoreView):
    """The Cosserat equilibrium of one robot, model setting and engaged-lock set.

    Unknowns ``x`` (size ``n_x``, dimensionless, ``x = y / y_scale``): the base reaction ``(n(0+), m(0+))``
    (6), then per interval ``k = 1..M`` the stage states (``d`` x 18, collocation only) and the node state
    ``y_k`` (18): ``n_states`` in all, the same for every lock layout of a grid. With locked portions
    they are followed by two lifted blocks that keep the Jacobian sparse: the rod lengths per subsegment
    (``n n_b``, subsegment-major, divided by ``L``; rows: lifted minus integrated length) and the axial
    forces of the locked rods (``n_b`` per portion, portion-major, divided by ``F_s``; rows:
    ``(f - E A_b (ell - ell*) / ell*) / F_s``). Parameters ``p``: see ``parameter_blocks``.

    Named CasADi Functions (``x`` scaled unknowns, ``p`` parameters):

    * ``residual(x, p) -> r`` (n_x,), dimensionless;
    * ``residual_jacobian(x, p) -> (J, r)`` (sparse);
    * ``residual_parameter_direction(x, p, dp) -> dr``: ``(dr/dp) dp``;
    * ``tangent(x, p, dp) -> dx``: ``-J^-1 (dr/dp) dp`` (sparse QR), the continuation predictor;
    * ``disk_frames(x) -> T_base_disk`` (4, 4 (n+1)), side by side, base first, [m];
    * ``states(x, p) -> (post, pre)`` (18, M+1) SI node states after and before the disk jumps;
    * ``rod_lengths(x) -> ell`` (n_b, n) [m] per rod and subsegment (the scheme's quadrature);
    * ``rod_forces(x, p) -> f`` (n_b, d) [N] axial force ``E A_b (ell - ell*) / ell*`` of each locked rod
      (tension positive) from the rod lengths of ``x`` (equal to the lifted unknowns at a solution);
    * ``disk_loads(x, p) -> (F, M)`` (3, n) [N], [N m]: resultant on disks 1..n about their centres;
    * ``rhs(y) -> (dy, rod_rates, u)``: the rod equations for one SI state ``y`` (18,): ``y'``, ``|P_k'|``
      (n_b,) and the local curvature ``u`` (3,) [1/m].

    The problem satisfies :class:`tdcr_nlp.solve.protocol.Problem`, what the solver back-ends need
    (``core``, ``n_x``, ``residual``, ``residual_jacobian``, ``x_scale``, ``scaled_norm``, ``pseudo_time_matrix``,
    ``stiffness``).
    """

    robot: Robot
    options: CosseratOptions
    layout: tuple[int, ...]
    portions: tuple[tuple[int, int], ...]
    core: CosseratCore = field(repr=False)
    portion_masks: np.ndarray = field(repr=False)
    clamped: np.ndarray = field(repr=False)

    @property
    def n_intervals(self) -> int:
        """``M = n N``."""
        return self.robot.n_disks * self.options.intervals_per_subsegment

    @property
    def n_states(self) -> int:
        """Number of state unknowns (``n_x`` without the lifted rod lengths and forces)."""
        return self.core.n_states

    def complete(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``x`` for this problem from a state vector of any lock layout on the same grid.

        A vector of size ``n_x`` is returned as is; otherwise its first ``n_states`` entries (the states, e.g.
        of an unlocked solution or of another layout) get the lifted rod lengths they integrate to and the
        rod forces those lengths imply under ``p``'s locked lengths.
        """
        x = np.asarray(x, dtype=float).ravel()
        if x.size == self.n_x:
            return x
        if x.size < self.n_states:
            raise ModelError(f"a start of size {x.size} does not fit this grid ({self.n_states} states)")
        full = np.concatenate([x[: self.n_states], np.zeros(self.n_x - self.n_states)])
        d, n_rods = len(self.portions), self.robot.n_rods
        if d and n_rods:
            n_lengths = n_rods * self.robot.n_disks
            lengths = self.rod_lengths(full).full()[:n_rods]  # (n_b, n)
            full[self.n_states : self.n_states + n_lengths] = lengths.T.ravel() / self.robot.length
            forces = self.rod_forces(full, p).full()[:n_rods, :d]
            full[self.n_states + n_lengths :] = forces.T.ravel() / self.core.force_scale
        return full

    def scaled_norm(self, dx: np.ndarray) -> float:
        """Max-norm of ``dx`` (the unknowns are already dimensionless)."""
        return float(np.max(np.abs(dx))) if len(dx) else 0.0

    @property
    def x_scale(self) -> np.ndarray:
        """Ones (n_x,): the unknowns are already dimensionless."""
        return np.ones(self.n_x)

    def pseudo_time_matrix(self) -> np.ndarray:
        """``V = I`` (n_x, n_x): every unknown moves in pseudo-time (no stiffness split is defined here)."""
        return np.eye(self.n_x)

    def stiffness(self, x: np.ndarray, p: np.ndarray, jacobian: np.ndarray | None = None) -> None:
        """None: the shooting unknowns have no stiffness conjugate to the moment balance (stability is the
        PCC model's, :meth:`tdcr_nlp.model.problem.StaticsProblem.stiffness`)."""
        return None

    def parameters(
        self,
        tensions: np.ndarray,
        wrenches: np.ndarray | None = None,
        gravity: np.ndarray | None = None,
        *,
        locked_lengths: np.ndarray | None = None,
        disk_masses: np.ndarray | None = None,
    ) -> np.ndarray:
        """Pack a parameter vector (SI).

        Parameters
        ----------
        tensions : (n_tendons,) [N]
        wrenches : (n, 6) [N, N m], base frame, row ``j-1`` for disk ``j``
        gravity : (3,) [m/s^2]
        locked_lengths : (d, n_b) [m]
        disk_masses : (n,) [kg], default the robot's
        """
        robot = self.robot
        d = len(self.portions)
        if locked_lengths is None:
            if d:
                raise ModelError("a locked layout needs locked_lengths")
            locked_lengths = np.zeros(0)
        locked_lengths = np.asarray(locked_lengths, dtype=float)
        if locked_lengths.size != d * robot.n_rods:
            raise ModelError(f"locked_lengths needs shape ({d}, {robot.n_rods}); got {locked_lengths.shape}")
        return pack_parameters(self.parameter_blocks, robot, portion_masks=self.portion_masks, clamped=self.clamped,
                               tensions=tensions, wrenches=wrenches, gravity=gravity, disk_masses=disk_masses,
                               locked_lengths=locked_lengths.reshape(d, robot.n_rods) if d else None)

    # ------------------------------------------------------------------ states <-> unknowns
    def x_from_state_function(self, state_at) -> np.ndarray:
        """The state part (size ``n_states``) of ``x`` from a function ``state_at(s, k) -> (18,)`` [SI].

        ``s`` is the arc length [m]; ``k > 0`` for a collocation point of interval ``k``, ``-k`` for node ``k``
        (the state after a disk jump there), ``0`` for the base. :meth:`complete` adds the lifted blocks.
        """
        core = self.core
        y_scale = core.y_scale
        x = np.zeros(self.n_states)
        h = self.robot.length / self.n_intervals
        base = np.asarray(state_at(0.0, 0), dtype=float)
        x[:6] = base[12:] / y_scale[12:]
        for k in range(1, self.n_intervals + 1):
            for r, tau in enumerate(core.stage_tau):
                offset = core.stage_offsets[k - 1, r]
                x[offset : offset + STATE_SIZE] = np.asarray(state_at((k - 1 + tau) * h, k), float) / y_scale
            offset = core.node_offsets[k]
            x[offset : offset + STATE_SIZE] = np.asarray(state_at(k * h, -k), float) / y_scale
        return x

    def straight_state(self) -> np.ndarray:
        """States (size ``n_states``) of the straight, unloaded rod (a root at zero load when unlocked)."""

        def state(s, _k):
            y = np.zeros(STATE_SIZE)
            y[2] = s
            y[3:12] = np.eye(3).ravel(order="F")
            return y

        return self.x_from_state_function(state)

    def resample_from(self, other: CosseratProblem, x_other: np.ndarray, p_other: np.ndarray) -> np.ndarray:
        """An initial guess (states, size ``n_states``) on this grid from a solution on another grid.

        Within each interval of ``other`` the SI states are interpolated linearly between the state after
        the jump at its start and the state before the jump at its end.
        """
        post, pre = (a.full() for a in other.states(x_other, p_other))
        s_nodes = other.core.node_s
        h_other = s_nodes[1] - s_nodes[0]
        m_other = len(s_nodes) - 1

        def state_at(s, k):
            # interval of the other grid: a node of this grid at the end of an interval (k < 0) belongs to
            # the interval ending there (pre-jump side) unless it is the base
            if k < 0:
                i = min(max(int(math.ceil(s / h_other - 1e-9)), 1), m_other)
            else:
                i = min(max(int(math.floor(s / h_other + 1e-9)) + 1, 1), m_other)
            w = (s - s_nodes[i - 1]) / h_other
            y = (1.0 - w) * post[:, i - 1] + w * pre[:, i]
            if k < 0 and abs(s - s_nodes[i]) < 1e-12 * self.robot.length:
                y = post[:, i]  # exactly a node of the other grid: take its post-jump state
            return y

        return self.x_from_state_function(state_at)

    # ------------------------------------------------------------------ outputs
    def rod_lengths_per_subsegment(self, x: np.ndarray) -> np.ndarray:
        """Rod lengths [m], shape (n, n_b): row ``j-1`` is subsegment ``j``."""
        return self.rod_lengths(x).full().T[:, : self.robot.n_rods]

    def portion_lengths(self, x: np.ndarray, portions: tuple[tuple[int, int], ...]) -> np.ndarray:
        """Rod lengths [m] of the given portions, shape (d, n_b)."""
        sub = self.rod_lengths_per_subsegment(x)
        return np.array([span_lengths(sub, portion) for portion in portions]).reshape(len(portions), self.robot.n_rods)


def _check_robot(robot: Robot) -> None:
    if robot.friction_coefficient > 0.0:
        raise ModelError("the Cosserat reference model is frictionless; got friction_coefficient > 0")


@lru_cache(maxsize=64)
def build_cosserat_problem(robot: Robot, options: CosseratOptions, layout: tuple[int, ...] = ()) -> CosseratProblem:
    """The Cosserat problem of ``robot`` with locks ``layout`` (cached; one symbolic build per portion count).

    Only the rods' ``rod_axial`` action is modelled for locked portions.
    """
    _check_robot(robot)
    layout = tuple(sorted(set(layout)))
    portions = check_layout(robot, layout)
    core = build_cosserat_core(geometry_key(robot), options.model_key, len(portions))
    masks, clamped = layout_masks(layout, robot.n_disks)
    return CosseratProblem(
        robot=robot,
        options=options,
        layout=layout,
        portions=portions,
        core=core,
        portion_masks=masks,
        clamped=clamped,
    )
