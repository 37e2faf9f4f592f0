"""The locked-TDCR static equilibrium of one robot and lock layout: :class:`StaticsProblem`, a cheap view of a
cached symbolic core (:mod:`tdcr_nlp.model.statics_build`, where the equations are) with the layout's portion
masks and clamp flags filled in; the memory and disk caches of the cores.

Only this package creates CasADi symbols.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial

import numpy as np

from tdcr_nlp.bounded_cache import BoundedCache
from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.layout import check_layout, layout_masks, locked_portions, subsegment_portions  # noqa: F401
from tdcr_nlp.model.parameters import VectorBlocks, pack_parameters
from tdcr_nlp.model.options import (BALANCES, LOCKING_FORMULATIONS, ROD_LENGTHS,  # noqa: F401 (part of this API)
                                    ModelOptions)
from tdcr_nlp.model.statics_build import (FUNCTION_NAMES, DeferredFunction, FunctionTable,  # noqa: F401 (this API)
                                          StaticsCore, build_core_uncached, function_names)
from tdcr_nlp.robot import Robot


class CoreView:
    """What every problem view shares: a symbolic core (``core``, with named ``functions``) plus one lock
    layout's parameter values. Named Functions of the core are attributes of the view."""

    def __getattr__(self, name: str):
        core = self.__dict__.get("core")
        if core is not None and name in core.functions:
            return core.functions[name]
        raise AttributeError(name)

    @property
    def n_x(self) -> int:
        """Number of unknowns."""
        return self.core.n_x

    @property
    def parameter_blocks(self) -> VectorBlocks:
        """Named slices of the parameter vector."""
        return self.core.parameter_blocks

    @property
    def build_time_s(self) -> float:
        """Time [s] the symbolic build took (once per core)."""
        return self.core.build_time_s

    def frames(self, x: np.ndarray) -> np.ndarray:
        """Disk frames ``T_base_disk`` [m], shape (n+1, 4, 4), base first (the core's ``disk_frames`` side by side,
        reshaped)."""
        flat = self.disk_frames(x).full()
        return flat.reshape(4, self.robot.n_disks + 1, 4).transpose(1, 0, 2)


@lru_cache(maxsize=64)
def _rotation_columns(n_q: int) -> tuple[np.ndarray, np.ndarray]:
    """Column order and signs of :meth:`StaticsProblem.times_rotation_map` for ``n_q`` curvature unknowns."""
    columns = (3 * np.arange(n_q // 3)[:, None] + np.array([1, 0, 2])).ravel()
    signs = np.tile(np.array([-1.0, 1.0, 1.0]), n_q // 3)
    columns.setflags(write=False)
    signs.setflags(write=False)
    return columns, signs


def eliminate_trailing(jacobian: np.ndarray, count: int) -> np.ndarray:
    """The Schur complement ``J_AA - J_AB J_BB^-1 J_BA`` of the last ``count`` rows and columns: the Jacobian
    of the other rows with respect to the other unknowns when the last rows hold the last unknowns (NaN where
    ``J_BB`` is singular or anything is not finite)."""
    a = jacobian.shape[0] - count
    block = jacobian[a:, a:]
    if not np.all(np.isfinite(jacobian)) or np.linalg.cond(block) > 1e14:
        return np.full((a, a), np.nan)
    return jacobian[:a, :a] - jacobian[:a, a:] @ np.linalg.solve(block, jacobian[a:, :a])


@dataclass(frozen=True, eq=False)
class StaticsProblem(CoreView):
    """The equilibrium of one robot, model setting and engaged-lock set, as named CasADi Functions.

    Unknowns ``x`` (size ``n_x``): ``q_1..q_n`` (3 each, [1/m]) then the internal moments of the locked
    portions (2 each, 3 for ``internal_moment_paper``, [N m]). Parameters ``p``: see
    ``parameter_blocks``; the lock layout's blocks (``portion_masks``, ``clamped``) are filled by
    :meth:`parameters` from ``layout``.

    Functions (all named, inputs ``x``/``p``):

    * ``residual(x, p) -> r`` (n_x,), dimensionless;
    * ``residual_jacobian(x, p) -> (J, r)``, J dense (n_x, n_x): an MX Function calling the SX Function
      ``residual_jacobian_factors`` (linear symbolic size; :mod:`tdcr_nlp.model.jacobian`);
    * ``residual_parameter_jacobian(x, p) -> Jp`` (n_x, n_p), mapped directional derivatives (tests, offline);
    * ``residual_parameter_direction(x, p, dp) -> dr``;
    * ``residual_tip_wrench_jacobian(x, p) -> Jw`` (n_x, 6): derivative with respect to the tip wrench;
    * ``disk_frames(x) -> T`` (4, 4 (n+1)), ``T_base_disk`` side by side, base first;
    * ``tip_pose_jacobian(x) -> (pose, J_pose)``: ``[O_n; vec(Q_n)]`` (12,) and its x-Jacobian (both thin MX
      Functions over ``disk_frames_of_curvatures(q)`` and ``tip_pose_jacobian_of_curvatures(q)``, which every
      portion count shares);
    * ``rod_lengths(q) -> ell`` (n_b, n) [m] per rod and subsegment;
    * ``tendon_piece_tensions(x, p) -> t`` (n_tendons, n) [N] (zero past the end disk);
    * ``rod_forces(x, p) -> f`` (n_b, d) [N] (``rod_axial``; zeros otherwise);
    * ``backbone_curves(q) -> (backbone, rods)``: points [m] along the backbone (3, 8 n + 1) and the rods
      (3 n_b, 8 n + 1), base frame, for drawing.
    """

    robot: Robot
    options: ModelOptions
    layout: tuple[int, ...]
    portions: tuple[tuple[int, int], ...]
    core: StaticsCore = field(repr=False)
    portion_masks: np.ndarray = field(repr=False)
    clamped: np.ndarray = field(repr=False)
    locked_subsegments: np.ndarray = field(repr=False)

    @property
    def n_moment_components(self) -> int:
        """Internal-moment components per portion (0 for ``rod_axial``)."""
        return self.core.n_moment_components

    @property
    def x_scale(self) -> np.ndarray:
        """Scale of each unknown: ``1/L`` for curvatures, ``E I_total / L`` for moments."""
        return self.core.x_scale

    @property
    def moment_scale(self) -> float:
        """``E I_total / L`` [N m], the divisor of the moment rows."""
        return self.core.moment_scale

    @property
    def n_q(self) -> int:
        """Number of curvature unknowns (``3 n`` for docs/model.md's model; ``k`` arcs and planar change it)."""
        return self.core.n_x - self.core.n_moment_components * self.core.n_portions - self.core.n_holes

    @property
    def n_holes(self) -> int:
        """Stick-slip hole unknowns (``ell``, the last ``n_holes`` entries of ``x``; 0 for the direction rule),
        the rod-friction piece forces included (the last ``n_rod_holes``)."""
        return self.core.n_holes

    @property
    def n_rod_holes(self) -> int:
        """Rod-friction piece forces (docs/model.md section 3.5), the last entries of ``x`` (0 without)."""
        return self.core.n_rod_holes

    @property
    def n_arcs(self) -> int:
        """Constant-curvature arcs of the backbone (``n`` times ``arcs_per_subsegment``)."""
        return self.robot.n_disks * self.options.arcs_per_subsegment

    def rotation_map(self) -> np.ndarray:
        """``dq/du`` (n_q, n_q): curvature unknowns per rotation ``u = (-ky, kx, eps)`` (identity if planar)."""
        if self.options.planar:
            return np.eye(self.n_q)
        block = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        return np.kron(np.eye(self.n_q // 3), block)

    def times_rotation_map(self, matrix: np.ndarray) -> np.ndarray:
        """``matrix @ rotation_map()`` (rows, n_q) without the product: the map only moves and negates columns
        (per arc, ``-ky`` is column 1 negated and ``kx`` column 0), so the values are the same, and at 128 disks
        it saves a 384 x 384 product per stability test."""
        if self.options.planar:
            return np.array(matrix, dtype=float)
        columns, signs = _rotation_columns(self.n_q)
        return matrix[:, columns] * signs

    def stiffness(self, x: np.ndarray, p: np.ndarray, jacobian: np.ndarray | None = None) -> np.ndarray:
        """The stiffness ``K = dr/du`` at fixed loads (docs/model.md section 10), ``u = (-ky, kx, eps)`` the rotation
        conjugate to each subsegment's moment balance; with internal moments, projected onto the null space of
        the locked-length constraints, ``Z^T K Z`` (so its size is ``n_q`` minus the constraints' rank).
        Dimensionless; the equilibrium is stable when every eigenvalue has a positive real part. ``jacobian``:
        the dense residual Jacobian at ``(x, p)`` when the caller has it."""
        jac = self.residual_jacobian(x, p)[0].full() if jacobian is None else np.asarray(jacobian)
        if self.n_holes:  # stick-slip: the hole rows hold the hole unknowns (docs/model.md section 3.4)
            jac = eliminate_trailing(jac, self.n_holes)
            if not np.all(np.isfinite(jac)):
                return jac[: self.n_q, : self.n_q]
        n_q = self.n_q
        stiffness = self.times_rotation_map(jac[:n_q, :n_q])
        if self.n_moment_components and self.portions:
            constraints = self.times_rotation_map(jac[n_q:, :n_q])
            _, singular, vt = np.linalg.svd(constraints)
            rank = int(np.sum(singular > 1e-12 * max(singular.max(initial=0.0), 1e-300)))
            basis = vt[rank:].T
            stiffness = basis.T @ stiffness @ basis
        return stiffness

    def pseudo_time_matrix(self) -> np.ndarray:
        """``V`` (n_x, n_x) of the overdamped motion ``V dx/dt = -r(x, p)``: each moment row moves its
        subsegment's rotation ``u`` (``du/dq`` on the curvature columns, so ``dr/du`` is the stiffness whose
        eigenvalues decide stability); the length-constraint rows and the internal moments are algebraic."""
        matrix = np.zeros((self.n_x, self.n_x))
        matrix[: self.n_q, : self.n_q] = np.linalg.inv(self.rotation_map())
        return matrix

    @property
    def n_p(self) -> int:
        """Size of the parameter vector."""
        return self.parameter_blocks.size

    def parameters(
        self,
        tensions: np.ndarray,
        wrenches: np.ndarray | None = None,
        gravity: np.ndarray | None = None,
        *,
        friction_direction: np.ndarray | None = None,
        locked_lengths: np.ndarray | None = None,
        youngs_modulus: float | None = None,
        friction_coefficient: float | None = None,
        disk_masses: np.ndarray | None = None,
        residual_offset: np.ndarray | None = None,
    ) -> np.ndarray:
        """Pack a parameter vector (SI units); defaults come from the robot description.

        Parameters
        ----------
        tensions : (n_tendons,) [N]
        wrenches : (n, 6) [N, N m], base frame, row ``j-1`` for disk ``j``
        gravity : (3,) [m/s^2]
        friction_direction : (n_tendons,) +1 pull / -1 release
        locked_lengths : (d, n_b) [m], reference rod lengths ``ell*`` of each locked portion
        """
        return pack_parameters(
            self.parameter_blocks, self.robot, portion_masks=self.portion_masks, clamped=self.clamped,
            tensions=tensions, wrenches=wrenches, gravity=gravity, friction_direction=friction_direction,
            friction_coefficient=friction_coefficient, disk_masses=disk_masses, locked_lengths=locked_lengths,
            youngs_modulus=youngs_modulus, residual_offset=residual_offset,
        )

    def split_x(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q (n_arcs, 3) [1/m], internal moments (d, m) [N m])`` from ``x`` (planar: ``ky = eps = 0``)."""
        if self.options.planar:
            q = np.zeros((self.n_arcs, 3))
            q[:, 0] = np.asarray(x[: self.n_q])
        elif self.options.constant_curvature:
            q = np.tile(np.asarray(x[:3]), (self.n_arcs, 1))
        else:
            q = np.asarray(x[: self.n_q]).reshape(self.n_arcs, 3)
        moments = np.asarray(x[self.n_q : self.n_x - self.n_holes])
        moments = moments.reshape(len(self.portions), self.n_moment_components)
        return q, moments

    def rod_lengths_per_subsegment(self, x: np.ndarray) -> np.ndarray:
        """Rod lengths [m], shape (n, n_b): row ``j-1`` is subsegment ``j``."""
        return self.rod_lengths(x[: self.n_q]).full().T

    def scaled_norm(self, dx: np.ndarray) -> float:
        """Max-norm of ``dx / x_scale`` (curvatures times L, moments over the moment scale)."""
        return float(np.max(np.abs(np.asarray(dx) / self.x_scale))) if len(dx) else 0.0


def geometry_key(robot: Robot) -> Robot:
    """The robot without what only enters as parameters (masses, lock positions, the friction coefficient's
    value; only whether there is friction changes the equations): the build cache key."""
    friction = 1.0 if robot.friction_coefficient > 0.0 else 0.0
    return replace(robot, disk_mass=0.0, lock_disks=(), lock_mass=0.0, disk_masses_override=None,
                   friction_coefficient=friction)


_CORE_STORE: list = [None]  # where built cores are kept (a FunctionStore of tdcr_nlp.solve.disk_cache), or None


def set_core_store(store) -> None:
    """Keep built cores in ``store`` (None: off, the default for the library): an object with
    ``load(robot, options, n_portions, names) -> {name: Function} | None`` and
    ``save(robot, options, n_portions, functions)``, where ``n_portions=None`` names the entry of
    :data:`PORTION_FREE_FUNCTIONS`, shared by every portion count. The model layer knows no files;
    :func:`tdcr_nlp.solve.disk_cache.set_build_cache` installs the on-disk one."""
    _CORE_STORE[0] = store
    _clear_core_caches()


def core_store():
    """The store :func:`set_core_store` installed (None: off)."""
    return _CORE_STORE[0]


def build_core(robot: Robot, options: ModelOptions, n_portions: int) -> StaticsCore:
    """The symbolic equilibrium for ``n_portions`` locked portions, built once (memory and optional disk cache).

    ``robot`` should be a :func:`geometry_key` (masses and lock positions are parameters).
    """
    return _build_core_cached(robot, options, n_portions)


def _keyed(core: StaticsCore, robot: Robot, options: ModelOptions, n_portions: int, start: float | None = None):
    build_time = core.build_time_s if start is None else time.perf_counter() - start
    return replace(core, build_key=(robot, options, n_portions), build_time_s=build_time)


# Functions of the curvatures alone, built the same for every number of locked portions: one entry of the store
# per robot and model (``n_portions=None``) holds them, and a core loaded from the store takes them from a core
# of the same robot and options already in memory instead of deserialising them again (docs/benchmarks.md
# "Start-up of tdcr-nlp solve", "Cache entries without the kinematics")
PORTION_FREE_FUNCTIONS = ("rod_lengths", "backbone_curves", "disk_frames_of_curvatures",
                          "tip_pose_jacobian_of_curvatures")
_PORTION_FREE: BoundedCache[dict] = BoundedCache(32)  # (robot, options) -> {name: Function} of cores in memory


def _remember_portion_free(robot: Robot, options: ModelOptions, functions: dict) -> None:
    assert isinstance(functions, FunctionTable)  # (a core's)
    _PORTION_FREE.put((robot, options), functions.entries(PORTION_FREE_FUNCTIONS))  # (none deserialised for this)


def _with_fallback(functions: dict, robot: Robot, options: ModelOptions, n_portions: int) -> dict:
    """The store's deferred Functions, each built afresh (the whole core, once) should it fail to load."""
    fresh: list = []

    def rebuilt(name: str):
        if not fresh:
            fresh.append(build_core_uncached(robot, options, n_portions).functions)
        return fresh[0][name]

    for name, function in functions.items():
        if isinstance(function, DeferredFunction) and function.fallback is None:
            function.fallback = partial(rebuilt, name)
    return functions


def _portion_free_functions(store, robot: Robot, options: ModelOptions) -> dict | None:
    shared = _PORTION_FREE.get((robot, options))
    return shared if shared is not None else store.load(robot, options, None, PORTION_FREE_FUNCTIONS)


# a robot with more disks has its new entries stored by a forked child while the build's caller goes on: storing a
# 128-disk core takes about as long as building it (docs/benchmarks.md, "Stored beside the build")
STORE_BESIDE_DISKS = 32


@lru_cache(maxsize=32)
def _build_core_cached(robot: Robot, options: ModelOptions, n_portions: int) -> StaticsCore:
    store = _CORE_STORE[0]
    if store is None:
        return _keyed(build_core_uncached(robot, options, n_portions), robot, options, n_portions)
    start = time.perf_counter()
    own_names = tuple(name for name in function_names(robot, options, n_portions)
                      if name not in PORTION_FREE_FUNCTIONS)
    shared = _portion_free_functions(store, robot, options)
    functions = None if shared is None else store.load(robot, options, n_portions, own_names)
    if shared is not None and functions is not None:
        core = build_core_uncached(robot, options, n_portions,
                                   functions=_with_fallback({**functions, **shared}, robot, options, n_portions))
        _remember_portion_free(robot, options, core.functions)
        return _keyed(core, robot, options, n_portions, start)
    core = build_core_uncached(robot, options, n_portions)
    beside = robot.n_disks > STORE_BESIDE_DISKS
    store.save(robot, options, n_portions, {name: core.functions[name] for name in own_names}, beside=beside)
    if shared is None:
        store.save(robot, options, None, {name: core.functions[name] for name in PORTION_FREE_FUNCTIONS},
                   beside=beside)
    _remember_portion_free(robot, options, core.functions)
    return _keyed(core, robot, options, n_portions)


def _clear_core_caches() -> None:
    _build_core_cached.cache_clear()
    _PORTION_FREE.clear()


build_core.cache_clear = _clear_core_caches  # type: ignore[attr-defined]
build_core.cache_info = _build_core_cached.cache_info  # type: ignore[attr-defined]


def core_cache_info():
    """``functools.lru_cache`` statistics (hits, misses, ...) of the in-memory core cache of :func:`build_core`."""
    return _build_core_cached.cache_info()


def dense_reference_core(robot: Robot, options: ModelOptions, n_portions: int) -> StaticsCore:
    """The core with ``residual_jacobian`` as the plain dense ``ca.jacobian(r, x)`` (not cached): kept only so
    that tests can show the structured Jacobian (:mod:`tdcr_nlp.model.jacobian`) equals it, and for
    ``scripts/bench_jacobian.py``."""
    return build_core_uncached(robot, options, n_portions, dense_reference=True)


@lru_cache(maxsize=256)
def build_statics_problem(robot: Robot, options: ModelOptions, layout: tuple[int, ...]) -> StaticsProblem:
    """The equilibrium Functions for ``robot`` with locks ``layout`` in place (cached, cheap after the first).

    Parameters
    ----------
    robot : Robot
    options : ModelOptions
    layout : tuple of int
        Engaged lock disks ``D``; consecutive pairs are the locked portions.
    """
    layout = tuple(sorted(set(layout)))
    portions = check_layout(robot, layout)
    n = robot.n_disks
    if options.locking == "internal_moment_paper" and portions and robot.n_rods != 3:
        raise ModelError("internal_moment_paper is square only for exactly three rods")
    if options.locking == "internal_moment" and portions:
        angles = np.array(robot.rods.angles if robot.rods is not None else ())
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        if np.linalg.matrix_rank(directions, tol=1e-9) < 2:
            raise ModelError("internal_moment needs two or more rods not all on one line through the backbone")
    if robot.rod_friction_coefficient > 0.0 and options.locking != "rod_axial":
        raise ModelError("rod friction (rod_friction_coefficient > 0) needs rod_axial locking: the rods must be "
                         "axial springs for a stuck hole to be determinate (docs/model.md section 3.5)")
    core = build_core(geometry_key(robot), options, len(portions))
    masks, clamped = layout_masks(layout, n)
    locked_sub = subsegment_portions(masks)
    return StaticsProblem(
        robot=robot,
        options=options,
        layout=layout,
        portions=portions,
        core=core,
        portion_masks=masks,
        clamped=clamped,
        locked_subsegments=locked_sub,
    )
