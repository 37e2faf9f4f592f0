"""Tests of the compliance studies of the seed's section VI (``tdcr_nlp.analysis.studies``; docs/model.md section 11).

* Fig. 7 / VI-C (``lock_position_study``, C-shape, locks {0, d, 16}, d = 1..15, configurations 1 and 2, both
  well-posed locking formulations): locking stiffens, and the unlocked C-shape CMI is the paper's 1.36.
* VI-B (``same_shape_study``, d = 4, 8, 12, both formulations): nearly the same shape, different compliance.

Each study runs once per module (module-scoped fixtures); the Fig. 7 C-shape sweep takes ~7 s for both
formulations (builds included), so it is not marked slow.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.studies import lock_position_study, same_shape_study
from tdcr_nlp.robot import seed_robot

FORMULATIONS = ("internal_moment", "rod_axial")
D_VALUES = list(range(1, 16))
PAPER_UNLOCKED_CMI = 1.36  # m/N, seed section VI-C (docs/model.md section 11)


@pytest.fixture(scope="module")
def fig7_rows() -> list[dict]:
    """Fig. 7 C-shape rows of both formulations (plus the unlocked C-shape rows, configuration 0)."""
    rows = lock_position_study(seed_robot(), d_values=D_VALUES, lockings=FORMULATIONS, shapes=("C",))
    print("\nFig. 7 C-shape CMI [m/N]:")
    print(f"{'locking':>16} {'config':>6} {'d':>3} {'success':>7} {'CMI':>10} {'cond':>10}")
    for row in rows:
        print(f"{row['locking']:>16} {row['configuration']:>6} {row['d']:>3} {row['success']!s:>7} "
              f"{row['cmi_m_N']:>10.5f} {row['jacobian_condition']:>10.4g}")
    return rows


@pytest.fixture(scope="module")
def same_shape_pairs() -> dict[str, list]:
    """``same_shape_study`` at d = 4, 8, 12 for both formulations, keyed by formulation."""
    return {locking: same_shape_study(seed_robot(), d_values=(4, 8, 12), locking=locking) for locking in FORMULATIONS}


def _unlocked(rows: list[dict], locking: str) -> dict:
    (row,) = [r for r in rows if r["locking"] == locking and r["configuration"] == 0]
    return row


# ------------------------------------------------------------------------------ 4. Fig. 7: locking stiffens
def test_fig7_every_run_converges(fig7_rows):
    assert len(fig7_rows) == len(FORMULATIONS) * (1 + 2 * len(D_VALUES))
    failed = [(r["locking"], r["configuration"], r["d"]) for r in fig7_rows if not r["success"]]
    assert not failed
    # the well-posed formulations are well conditioned: every CMI means something, every state is stable
    assert not any(r["near_singular"] for r in fig7_rows)
    assert all(r["stable"] for r in fig7_rows)
    assert all(math.isfinite(r["cmi_m_N"]) and r["cmi_m_N"] > 0 for r in fig7_rows)


@pytest.mark.parametrize("locking", FORMULATIONS)
def test_unlocked_c_shape_cmi_is_the_papers(fig7_rows, locking):
    """With the assumed robot parameters (docs/model.md section 1) the unlocked C-shape CMI is the paper's 1.36 m/N.

    2 % tolerance: the parameters (E, diameters) are assumed, not published; 2 % of the CMI (a product of three
    compliances) is ~0.7 % per compliance (measured 1.3569, -0.23 %).
    """
    cmi = _unlocked(fig7_rows, locking)["cmi_m_N"]
    print(f"\n{locking}: unlocked C-shape CMI {cmi:.6f} m/N (paper {PAPER_UNLOCKED_CMI})")
    assert abs(cmi / PAPER_UNLOCKED_CMI - 1.0) < 0.02


def test_unlocked_c_shape_is_the_same_in_both_formulations(fig7_rows):
    """No portion is locked: the two formulations are the same model there."""
    a, b = (_unlocked(fig7_rows, locking) for locking in FORMULATIONS)
    assert a["cmi_m_N"] == pytest.approx(b["cmi_m_N"], rel=1e-9)


@pytest.mark.parametrize("configuration", (1, 2))
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_locking_stiffens(fig7_rows, locking, configuration):
    """Every locked C-shape (locks {0, d} or {d, 16} engaged, d = 1..15) is stiffer than the unlocked one.

    Strict inequality, no margin: the tightest case is configuration 2 at d = 15 (one locked subsegment at the
    tip), measured 1.3509 against 1.3569 (-0.44 %).
    """
    unlocked = _unlocked(fig7_rows, locking)["cmi_m_N"]
    rows = [r for r in fig7_rows if r["locking"] == locking and r["configuration"] == configuration]
    assert sorted(r["d"] for r in rows) == D_VALUES
    not_stiffer = [(r["d"], r["cmi_m_N"]) for r in rows if not r["cmi_m_N"] < unlocked]
    assert not not_stiffer, f"unlocked CMI {unlocked}: {not_stiffer}"


# ------------------------------------------------------------------------------ 5. VI-B: same shape, other stiffness
def test_same_shape_table(same_shape_pairs):
    """The VI-B table (both formulations), printed, and its rows checked against the pairs' shapes."""
    print("\nsame shape, different stiffness (VI-B):")
    print(f"{'locking':>16} {'d':>3} {'ok':>5} {'max gap [mm]':>12} {'tip gap [mm]':>12} "
          f"{'CMI prox [m/N]':>14} {'CMI dist [m/N]':>14} {'dist/prox':>9}")
    for locking, pairs in same_shape_pairs.items():
        for pair in pairs:
            row = pair.row(locking)
            print(f"{locking:>16} {row['d']:>3} {row['success']!s:>5} {1e3 * row['max_disk_distance_m']:>12.4f} "
                  f"{1e3 * row['tip_distance_m']:>12.4f} {row['cmi_proximal_locked_m_N']:>14.5f} "
                  f"{row['cmi_distal_locked_m_N']:>14.5f} {row['cmi_ratio_distal_over_proximal']:>9.3f}")
    # each row states what its pair's sequences give, recomputed here from the solved shapes
    for locking, pairs in same_shape_pairs.items():
        for pair in pairs:
            row = pair.row(locking)
            proximal, distal = pair.proximal.final, pair.distal.final
            gaps = np.linalg.norm(proximal.disk_positions - distal.disk_positions, axis=1)
            assert row["locking"] == locking and row["d"] == pair.d and row["success"] is True
            assert row["max_disk_distance_m"] == pytest.approx(gaps.max(), rel=1e-12)
            assert row["tip_distance_m"] == pytest.approx(gaps[-1], rel=1e-12)
            assert row["cmi_proximal_locked_m_N"] == pytest.approx(compliance(proximal).cmi, rel=1e-12)
            assert row["cmi_distal_locked_m_N"] == pytest.approx(compliance(distal).cmi, rel=1e-12)
            assert row["cmi_ratio_distal_over_proximal"] == pytest.approx(
                row["cmi_distal_locked_m_N"] / row["cmi_proximal_locked_m_N"], rel=1e-12)


@pytest.mark.parametrize("locking", FORMULATIONS)
def test_same_shape_pairs_converge(same_shape_pairs, locking):
    pairs = same_shape_pairs[locking]
    assert [p.d for p in pairs] == [4, 8, 12]
    for pair in pairs:
        assert pair.success, (pair.d, pair.proximal.final.message, pair.distal.final.message)
        assert len(pair.proximal.steps) == len(pair.distal.steps) == 2
        assert not pair.proximal_compliance.near_singular and not pair.distal_compliance.near_singular


@pytest.mark.parametrize("locking", FORMULATIONS)
def test_same_shape_different_stiffness_at_d8(same_shape_pairs, locking):
    """At d = 8 the two sequences give nearly the same shape but CMIs more than a factor 2 apart
    (measured ~5.7, the distal-locked sequence ending with the proximal half free being the softer one)."""
    (pair,) = [p for p in same_shape_pairs[locking] if p.d == 8]
    ratio = pair.cmi_ratio
    assert max(ratio, 1.0 / ratio) > 2.0, ratio


@pytest.mark.parametrize("locking", FORMULATIONS)
def test_same_shape_pairs_are_close(same_shape_pairs, locking):
    """Seed VI-B: the shapes differ by "a fraction of a millimetre to a few millimetres": every disk of every
    pair within 5 mm (measured at most 2.7 mm); and they are not identical (the locked portion still bends a
    little under the later tension), so the gap is above 1 um."""
    for pair in same_shape_pairs[locking]:
        assert 1e-6 < pair.max_disk_distance_m < 5e-3, (pair.d, pair.max_disk_distance_m)


def test_fig7_runs_share_their_first_step_and_give_the_rows_of_runs_solved_alone(monkeypatch):
    """The runs of one shape and configuration share their rest state and first step (solved once: the lock at d
    is a parameter that step does not use); every row equals, bit for bit, that of the same study with each run
    solved alone."""
    from tdcr_nlp.analysis import studies
    from tdcr_nlp.analysis.sequence import SequenceRunner

    first_steps = []
    original = SequenceRunner.step

    def counted(self, previous, step, index, environment, first):
        if index == 1:
            first_steps.append(step)
        return original(self, previous, step, index, environment, first)

    monkeypatch.setattr(SequenceRunner, "step", counted)
    kwargs = dict(d_values=[3, 8, 13], lockings=("rod_axial",), shapes=("C", "S"))
    shared = lock_position_study(seed_robot(), **kwargs)
    # each distinct first step once: configuration 1's (the unlocked C-shape, the C- and the S-shape start alike)
    # and configuration 2's of each shape
    assert len(first_steps) == len(set(first_steps)) == 3
    first_steps.clear()

    class Forgetful(studies.BoundedCache):
        def put(self, key, value):  # nothing is kept: every run solves its own first step
            return None

    monkeypatch.setattr(studies, "_SHARED_STARTS", Forgetful(16))
    alone = lock_position_study(seed_robot(), **kwargs)
    assert len(first_steps) == 1 + 4 * 3
    assert len(shared) == len(alone) == 1 + 4 * 3
    for ours, theirs in zip(shared, alone, strict=True):
        assert ours.keys() == theirs.keys()
        for key in ours:
            if isinstance(ours[key], float) and math.isnan(ours[key]):
                assert math.isnan(theirs[key]), key
            else:
                assert ours[key] == theirs[key], (key, ours[key], theirs[key])
