"""The plan's stiffness phase gives the same answer from starts perturbed at rounding level.

``configs/inverse/plan_tip.yaml``'s order [0, 8] has (at least) two local optima of ``log CMI + effort``
(-3.285 and -3.815); with IPOPT's default limited-memory settings, which one a run reached, and whether it ended
at the acceptable level or the iteration cap, was decided by rounding (docs/benchmarks.md, "The plan's stiffness
phase converged"). With the CMI phases' settings (``driver.cmi_phase_ipopt_settings``) every start converges to one;
with IPOPT's defaults the start scaled by 1 + 1e-12 ended at the iteration cap (the slow test fails).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import tdcr_nlp.analysis.inverse.driver as driver
import tdcr_nlp.analysis.inverse.planning as planning
from tdcr_nlp.analysis.inverse import PlanTarget, plan_actuation
from tdcr_nlp.inverse_config import load_inverse

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "inverse" / "plan_tip.yaml"


def _plan_with_start_scaled(monkeypatch, factor: float):
    original = planning.run_ipopt

    def scaled(nlp, solver, build_time, w0, p, **bounds):
        return original(nlp, solver, build_time, np.asarray(w0, dtype=float) * factor, p, **bounds)

    monkeypatch.setattr(planning, "run_ipopt", scaled)
    config = load_inverse(CONFIG, "plan")
    cfg, scenario = config.config, config.scenario
    target = PlanTarget(tip_position=tuple(cfg.target.tip_position_m),
                        position_tolerance=cfg.target.position_tolerance_m,
                        direction_tolerance=math.radians(cfg.target.direction_tolerance_deg))
    plan = plan_actuation(scenario.robot, target, orders=[(0, 8)], stiffness=cfg.stiffness,
                          effort_weight=cfg.effort_weight, environment=config.environment, model=scenario.model,
                          solver=scenario.solver, options=config.options)
    monkeypatch.undo()
    return plan


def test_cmi_phase_settings_disable_the_acceptable_stop():
    settings = dict(driver.cmi_phase_ipopt_settings(driver.InverseOptions(max_iterations=100)))
    assert settings == {"acceptable_iter": 0, "limited_memory_max_history": driver.CMI_PHASE_HISTORY,
                        "max_iter": 100 * driver.CMI_PHASE_ITERATIONS_FACTOR}


@pytest.mark.slow
def test_plan_stiffness_phase_is_independent_of_rounding_in_its_start(monkeypatch):
    plans = [_plan_with_start_scaled(monkeypatch, factor) for factor in (1.0, 1.0 + 1e-15, 1.0 + 1e-12, 1.0 - 1e-12)]
    reference = plans[0].alternatives[0]
    for plan in plans:
        assert plan.success, plan.message
        best = plan.alternatives[0]
        assert [phase.status for phase in best.phases] == ["Solve_Succeeded", "Solve_Succeeded"]
        # the two local optima differ by more than 1 N in every step; the runs agree to the solver's precision
        np.testing.assert_allclose(best.tensions, reference.tensions, rtol=0, atol=1e-6)
        assert best.score == pytest.approx(reference.score, abs=1e-6)
        assert best.tip_error_m == pytest.approx(reference.tip_error_m, abs=1e-8)
