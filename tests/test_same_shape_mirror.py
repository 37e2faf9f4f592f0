"""Same shape's tie-break between mirror-image optima (tdcr_nlp/analysis/inverse/same_shape.py; docs/scenario.md,
"Inverse problem ``kind: same_shape``"): a problem symmetric about the base x-z plane whose best answer is not
symmetric has two optima, mirror images; which one IPOPT reaches is decided by rounding, and the canonical one is
returned. Six-disk seed robot (quick symbolic builds)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from tdcr_nlp.analysis.inverse import find_same_shape, target_from_sequence
from tdcr_nlp.analysis.inverse.same_shape import MIRROR_TENSION_TOLERANCE_N, is_canonical, mirror_permutation
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.results_io import to_record
from tdcr_nlp.robot import seed_robot

# a proximal-lock S-shape, symmetric about the x-z plane (tendons 1 and 2 mirror each other)
TARGET_SEQUENCE = [Step((0,), (2.0, 0.0, 0.0)), Step((0, 3), (0.0, 4.0, 4.0))]


@cache
def robot():
    return seed_robot(n_disks=6, lock_disks=(0, 2, 3, 4, 6), disk_mass=0.0)


@cache
def target() -> np.ndarray:
    return target_from_sequence(robot(), TARGET_SEQUENCE)


def start(t1: float, t2: float) -> list[Step]:
    return [Step((6,), (0.0, t1, t2)), Step((3, 6), (2.0, 0.0, 0.0))]


def test_mirror_permutation_only_for_a_symmetric_problem():
    weights = np.ones(7)
    steps = start(4.0, 3.6)  # the start's tensions are not part of the problem (they are the unknowns)
    np.testing.assert_array_equal(mirror_permutation(robot(), steps, Environment(), target(), weights), [0, 2, 1])
    off_plane = target().copy()
    off_plane[4, 1] += 1e-6
    assert mirror_permutation(robot(), steps, Environment(), off_plane, weights) is None
    unweighted = weights.copy()
    unweighted[4] = 0.0  # a disk without weight does not count
    assert mirror_permutation(robot(), steps, Environment(), off_plane, unweighted) is not None
    assert mirror_permutation(robot(), steps, Environment((0.0, -9.81, 0.0)), target(), weights) is None
    sideways = [Step(step.locked, step.tensions, loads=(PointWrench(6, (0.0, 0.01, 0.0)),)) for step in steps]
    assert mirror_permutation(robot(), sideways, Environment(), target(), weights) is None


def test_canonical_rule_picks_one_of_a_mirror_pair():
    perm = np.array([0, 2, 1])
    answer = np.array([[0.0, 4.4, 4.1], [2.5, 1.3, 1.35]])
    assert is_canonical(answer, perm)  # step 1 decides: tendon 1 pulls harder than its mirror
    assert not is_canonical(answer[:, perm], perm)
    tied = np.array([[0.0, 4.4, 4.4 + 0.1 * MIRROR_TENSION_TOLERANCE_N], [2.5, 1.35, 1.3]])
    assert is_canonical(tied, perm) and not is_canonical(tied[:, perm], perm)  # step 1 ties, step 2 decides
    assert is_canonical(np.array([[1.0, 2.0, 2.0]]), perm)  # a symmetric answer is its own mirror


def test_mirrored_starts_get_the_one_canonical_answer():
    """Without the tie-break (main before it) the start (0, 3.6, 4) returned the mirror image of the start (0, 4,
    3.6)'s answer, 5.9 mm away at a disk; rounding decides the side even from the symmetric start (0, 4, 4)."""
    results = [find_same_shape(robot(), target(), start(t1, t2), cmi_objective="max", shape_tolerance=3e-3)
               for t1, t2 in ((4.0, 3.6), (3.6, 4.0), (4.0, 4.0))]
    perm = np.array([0, 2, 1])
    first = results[0]
    for result in results:
        assert result.success, result.message
        assert is_canonical(result.tensions, perm)
        np.testing.assert_allclose(result.disk_positions, first.disk_positions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(result.tensions, first.tensions, rtol=0, atol=1e-8)
        assert result.cmi == pytest.approx(first.cmi, rel=1e-10)
        assert to_record(result)["mirrored"] is result.mirrored
    # the optimum is genuinely not symmetric: its mirror is another shape, millimetres away
    assert np.max(np.abs(first.disk_positions[:, 1])) > 1e-3
    assert abs(first.tensions[0, 1] - first.tensions[0, 2]) > 0.1


@pytest.mark.slow
def test_same_shape_vi_b_answer_does_not_depend_on_rounding_of_the_cmi_phase_start(monkeypatch, tmp_path):
    """``tdcr-nlp same-shape configs/inverse/same_shape_vi_b.yaml`` with the CMI phase's start moved by 1e-15
    relative (seeded): without the escape from a mirror-symmetric answer, seeds 2 and 3 ended at the symmetric saddle
    between the two mirror optima (tensions 0.024 N away, objective 2.10929 against 2.10927); every run now gives the
    one canonical answer."""
    import json

    from tdcr_nlp.analysis.inverse import same_shape
    from tdcr_nlp.cli import main

    original = same_shape.run_ipopt
    answers = []
    for seed in range(4):
        calls = []

        def perturbed(nlp, solver, build, w0, p, seed=seed, calls=calls, **bounds):
            calls.append(1)
            if len(calls) == 1:  # the CMI phase (the shape fit runs in the driver)
                w0 = np.asarray(w0) * (1 + 1e-15 * np.random.default_rng(seed).uniform(-1, 1, len(w0)))
            return original(nlp, solver, build, w0, p, **bounds)

        monkeypatch.setattr(same_shape, "run_ipopt", perturbed)
        out = tmp_path / str(seed)
        assert main(["same-shape", "configs/inverse/same_shape_vi_b.yaml", "--out", str(out), "--quiet"]) == 0
        answers.append(json.loads((out / "result.json").read_text())["result"])
    tensions = [np.array(answer["tensions_N"]) for answer in answers]
    positions = [np.array(answer["disk_positions_m"]) for answer in answers]
    for k in range(1, len(answers)):
        np.testing.assert_allclose(tensions[k], tensions[0], rtol=0, atol=1e-8)
        np.testing.assert_allclose(positions[k], positions[0], rtol=0, atol=1e-9)
    assert abs(tensions[0][0, 1] - tensions[0][0, 2]) > 0.01  # the mirror-asymmetric optimum
