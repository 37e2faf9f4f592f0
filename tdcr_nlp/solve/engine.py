"""The runner's hot path (layer 3): a problem's Functions evaluated through FunctionBuffers, and the
linearisation of the last accepted equilibrium, reused wherever the same Jacobian is needed.

A Python-level ``ca.Function`` call costs about 20 us plus the DM conversions; a FunctionBuffer trigger costs
well under 1 us (measured with CasADi 3.8). :class:`ProblemEvaluator` keeps one buffer per Function
of a symbolic core (``residual``, ``residual_jacobian``, ``residual_parameter_direction`` and the composed
``step_outputs`` of :mod:`tdcr_nlp.model.outputs`), compiled where asked for and available
(:mod:`tdcr_nlp.solve.compiled`).

:class:`Linearization` holds ``J = dr/dx`` and its inverse at one point ``(x, p)``. The sequence runner
evaluates it once per accepted point and uses it for

* the tangent predictor of the next substep, ``dx = -J^{-1} (dr/dp) dp`` (implicit-function theorem);
* the corrector (:func:`chord_correct`): chord iterations ``x <- x - J^{-1} r(x, p')`` from the predicted
  point, accepted only when the residual re-evaluated at the returned point meets the tolerance (the same
  test every back-end passes), otherwise the configured method takes over;
* the stability test and the compliance matrix at a solved step.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.outputs import COMPLIANCE_TERM_NAMES, STEP_OUTPUT_NAMES


class FunctionBuffers:
    """FunctionBuffer views of one ``ca.Function`` with persistent numpy input and output arrays.

    ``inputs[i]`` is the dense input ``i``; each output holds its structural nonzeros (column-major), and
    :meth:`dense` scatters output ``i`` into a dense matrix.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.sparsity = [function.sparsity_out(i) for i in range(function.n_out())]
        self.nonzeros = [np.zeros(sp.nnz()) for sp in self.sparsity]
        self.buffer, self.trigger = function.buffer()
        for i, values in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(values))  # type: ignore[call-arg, arg-type]
        for i, values in enumerate(self.nonzeros):
            self.buffer.set_res(i, memoryview(values))  # type: ignore[call-arg, arg-type]
        # per output, fixed: its shape, whether it is dense, and its nonzeros' (row, column) indices as index arrays
        # (CasADi's Sparsity queries and list indexing cost microseconds per call on the hot path)
        self._shapes = [sp.shape for sp in self.sparsity]
        self._dense = [sp.is_dense() for sp in self.sparsity]
        self._triplets = [tuple(np.asarray(v, dtype=np.intp) for v in sp.get_triplet()) for sp in self.sparsity]
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise ModelError(f"{function.name()}: input {i} must be dense for FunctionBuffers")

    def __call__(self, *arguments: np.ndarray) -> list[np.ndarray]:
        """Evaluate with ``arguments`` (inputs left out keep their values); returns the outputs' nonzeros
        (views that the next call overwrites)."""
        for target, value in zip(self.inputs, arguments, strict=False):
            target[:] = value
        self.trigger()
        return self.nonzeros

    def dense(self, index: int) -> np.ndarray:
        """Output ``index`` of the last evaluation as a dense matrix."""
        rows, cols = self._triplets[index]
        out = np.zeros(self._shapes[index])
        out[rows, cols] = self.nonzeros[index]
        return out

    def dense_column_major(self, index: int) -> np.ndarray:
        """Output ``index`` of the last evaluation, dense, when its sparsity is dense (a copy)."""
        if self._dense[index]:
            return self.nonzeros[index].reshape(self._shapes[index], order="F").copy()
        return self.dense(index)


def jacobian_and_residual(buffers: FunctionBuffers, x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(J, r)`` at ``(x, p)``, (n_x, n_x) and (n_x,), dense copies, from ``residual_jacobian``'s buffers: the
    same values as a call of the Function, without its Python-level cost."""
    outputs = buffers(x, p)
    return buffers.dense_column_major(0), outputs[1].copy()


@dataclass(frozen=True)
class Linearization:
    """The residual and its Jacobian at one point (dimensionless residual; SI unknowns).

    Attributes
    ----------
    x : ndarray, shape (n_x,)
    p : ndarray, shape (n_p,)
    residual : ndarray, shape (n_x,)
        ``r(x, p)``.
    jacobian : ndarray, shape (n_x, n_x)
        ``dr/dx`` at ``(x, p)``.
    inverse : ndarray or None, shape (n_x, n_x)
        ``J^{-1}``; None when ``J`` is singular or not finite.
    """

    x: np.ndarray = field(repr=False)
    p: np.ndarray = field(repr=False)
    residual: np.ndarray = field(repr=False)
    jacobian: np.ndarray = field(repr=False)
    inverse: np.ndarray | None = field(repr=False)

    @property
    def residual_norm(self) -> float:
        """Max-norm of the residual at ``x`` (inf when anything is not finite)."""
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.residual))):
            return float("inf")
        return float(np.max(np.abs(self.residual), initial=0.0))

    def at(self, x: np.ndarray, p: np.ndarray) -> bool:
        """Whether this is the linearisation at exactly ``(x, p)``."""
        return np.array_equal(self.x, x) and np.array_equal(self.p, p)

    def solve(self, rhs: np.ndarray) -> np.ndarray | None:
        """``J^{-1} rhs``, or None when ``J`` is singular."""
        return None if self.inverse is None else self.inverse @ rhs


class ProblemEvaluator:
    """Buffered evaluation of one symbolic core's Functions (see the module docstring).

    ``functions``: the hot-path Functions by name (``residual``, ``residual_jacobian``,
    ``residual_parameter_direction``, ``step_outputs``, ``compliance_terms``), compiled or not. The lock layout
    enters through ``p``, so one evaluator serves every layout of a core.
    """

    def __init__(self, functions: Mapping[str, ca.Function], compiled: bool):
        self.compiled = compiled
        self._functions = functions
        self._residual = FunctionBuffers(functions["residual"])
        self._jacobian = FunctionBuffers(functions["residual_jacobian"])
        self._direction = FunctionBuffers(functions["residual_parameter_direction"])
        self._outputs = FunctionBuffers(functions["step_outputs"])
        self._compliance_terms: FunctionBuffers | None = None  # on the first compliance (most cores never need it)

    def residual(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``r(x, p)`` (n_x,), a copy."""
        return self._residual(x, p)[0].copy()

    def linearize(self, x: np.ndarray, p: np.ndarray) -> Linearization:
        """``r`` and ``J`` at ``(x, p)`` from one Jacobian evaluation, with ``J``'s inverse."""
        x = np.array(x, dtype=float)
        p = np.array(p, dtype=float)
        jacobian, residual = jacobian_and_residual(self._jacobian, x, p)
        inverse = None
        if np.all(np.isfinite(jacobian)):
            try:
                inverse = np.linalg.inv(jacobian)
            except np.linalg.LinAlgError:
                inverse = None
            if inverse is not None and not np.all(np.isfinite(inverse)):
                inverse = None
        return Linearization(x=x, p=p, residual=residual, jacobian=jacobian, inverse=inverse)

    def direction(self, x: np.ndarray, p: np.ndarray, dp: np.ndarray) -> np.ndarray:
        """``(dr/dp) dp`` at ``(x, p)`` (n_x,), a copy."""
        return self._direction(x, p, dp)[0].copy()

    def outputs(self, x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        """``T_base_disk`` (4, 4 (n+1)), ``ell`` (n_b, n), ``t`` (n_tendons, n), ``f`` (n_b, d) at ``(x, p)``."""
        self._outputs(x, p)
        return {name: self._outputs.dense_column_major(i) for i, name in enumerate(STEP_OUTPUT_NAMES)}

    def compliance_terms(self, x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        """``Jw`` (n_x, 6), ``pose`` (12, 1) and ``J_pose`` (12, n_x) at ``(x, p)``."""
        if self._compliance_terms is None:
            self._compliance_terms = FunctionBuffers(self._functions["compliance_terms"])
        terms = self._compliance_terms
        terms(x, p)
        return {name: terms.dense(i) for i, name in enumerate(COMPLIANCE_TERM_NAMES)}


class _VirtualMachineFunctions(Mapping):
    """A core's own (VM) hot-path Functions by name, each composed on first use
    (:func:`tdcr_nlp.solve.compiled.hot_path_function`): ``compliance_terms`` (about 20 ms to expand on the seed
    robot) only for a core whose compliance is computed. It refers to the core weakly, as the evaluators'
    cache does (an evaluator lives as long as its core)."""

    def __init__(self, core):
        self._core = weakref.ref(core)

    def __getitem__(self, name: str) -> ca.Function:
        from tdcr_nlp.solve.compiled import hot_path_function

        core = self._core()
        if core is None:
            raise ModelError("the symbolic core of this evaluator is gone")
        return hot_path_function(core, name)

    def __iter__(self):
        from tdcr_nlp.solve.compiled import COMPILED_NAMES

        return iter(COMPILED_NAMES)

    def __len__(self) -> int:
        from tdcr_nlp.solve.compiled import COMPILED_NAMES

        return len(COMPILED_NAMES)


_EVALUATORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def evaluator(problem, compiled: bool | str = False) -> ProblemEvaluator:
    """The (shared) evaluator of ``problem``'s core; ``compiled`` (``True``, ``False`` or ``"auto"``, see
    :func:`tdcr_nlp.solve.compiled.resolve_compiled`): the Functions through generated C where a compiler works
    (:func:`tdcr_nlp.solve.compiled.compiled_functions`), the VM otherwise (``evaluator(...).compiled`` says
    which ran)."""
    from tdcr_nlp.solve.compiled import compiled_functions, resolve_compiled

    wanted = resolve_compiled(compiled)
    slot = "auto" if compiled == "auto" else wanted  # auto: a library only where one is cached already
    per_core = _EVALUATORS.setdefault(problem.core, {})
    if slot not in per_core:
        built = compiled_functions(problem, build_missing=compiled is True) if wanted else None
        if built is not None and built.compiled:
            per_core[slot] = ProblemEvaluator(built.functions, True)
        else:
            per_core[slot] = ProblemEvaluator(_VirtualMachineFunctions(problem.core), False)
    return per_core[slot]


@dataclass(frozen=True)
class ChordResult:
    """Outcome of :func:`chord_correct`: the point reached, its residual, the iteration count and whether the
    residual re-evaluated there meets the tolerance."""

    x: np.ndarray = field(repr=False)
    residual: np.ndarray = field(repr=False)
    iterations: int
    success: bool

    @property
    def residual_norm(self) -> float:
        """Max-norm of the residual at ``x`` (inf when not finite)."""
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.residual))):
            return float("inf")
        return float(np.max(np.abs(self.residual), initial=0.0))


def chord_correct(
    evaluator_: ProblemEvaluator,
    linearization: Linearization,
    x0: np.ndarray,
    p: np.ndarray,
    tolerance: float,
    *,
    max_iterations: int = 12,
    contraction: float = 0.5,
) -> ChordResult:
    """Chord iterations ``x <- x - J0^{-1} r(x, p)`` with the Jacobian ``J0`` of ``linearization``.

    The residual is evaluated at every iterate, so the returned residual is that of the returned point. Stops
    with success when ``max|r| <= 0.01 tolerance`` (the target of the Newton back-end), or when the max-norm no
    longer falls by ``contraction`` in one iteration (round-off) while it meets ``tolerance``; without success
    when it stalls above ``tolerance``, is not finite, or the iterations run out. ``J0`` is never refreshed: a
    failed chord hands over to the configured method.
    """
    x = np.array(x0, dtype=float)
    r = evaluator_.residual(x, p)
    target = 0.01 * tolerance
    norm = float(np.max(np.abs(r), initial=0.0))
    if linearization.inverse is None:
        return ChordResult(x, r, 0, False)
    for iteration in range(max_iterations + 1):
        if not np.isfinite(norm):
            return ChordResult(x, r, iteration, False)
        if norm <= target:
            return ChordResult(x, r, iteration, True)
        if iteration == max_iterations:
            break
        x_new = x - linearization.inverse @ r
        r_new = evaluator_.residual(x_new, p)
        new_norm = float(np.max(np.abs(r_new), initial=0.0))
        if not (np.isfinite(new_norm) and new_norm <= contraction * norm):
            return ChordResult(x, r, iteration + 1, norm <= tolerance)
        x, r, norm = x_new, r_new, new_norm
    return ChordResult(x, r, max_iterations, norm <= tolerance)
