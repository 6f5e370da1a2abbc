"""Closed-loop claims of docs/piloting.md, on a short seeded point-mass run (app.pilot).

These check the findings the pilot reports, with the shipped operator and assistant:
the oracle blend removes most of the deviation, the paper's method taken literally
makes it worse, and the variant the study protocols use does not (see docs/piloting.md).
"""
import numpy as np
import pytest

from app.pilot import SimulatedParticipant, point_mass_trial
from assist import AssistConfig, ConstraintAssistant, OracleAssistant
from study.tasks import get_task

PEOPLE = [SimulatedParticipant(i, seed=0).params for i in range(3)]


def mean_deviation(task_name, make, hz=60.0, limit=12.0):
    task = get_task(task_name)
    devs = [point_mass_trial(task, make(task), p, seed=100 + i, control_hz=hz, time_limit_s=limit)
            ["mean_deviation_m"] for i, p in enumerate(PEOPLE)]
    return float(np.mean(devs))


def oracle(task):
    cfg = AssistConfig(confidence="fixed", fixed_confidence=0.6, normal_only=True)
    return OracleAssistant(lambda s: task.closest(s)[:2], cfg, task.dim)


def inferred(**kw):
    return lambda task: ConstraintAssistant(AssistConfig(**kw), task.dim)


@pytest.mark.parametrize("task", ["line", "semicircle"])
def test_oracle_blend_removes_most_of_the_deviation(task):
    none = mean_deviation(task, lambda t: None)
    assert none > 0.002                                    # the operator is imperfect
    assert mean_deviation(task, oracle) < 0.1 * none


def test_paper_method_taken_literally_increases_deviation():
    # as in protocols/study1_single_constraint.toml before tuning: M = 150, D = 3, gamma1 = 2
    none = mean_deviation("line", lambda t: None)
    paper = mean_deviation("line", inferred(variant="paper", window=150, components=3, gamma1=2.0,
                                            confidence="c1"))
    assert paper > 2.0 * none


def test_gentle_variant_assists_without_changing_deviation_much():
    # the variant protocols/study1_single_constraint.toml uses: felt (c ~ 0.2), but no better than none
    task = get_task("line")
    none = mean_deviation("line", lambda t: None)
    gentle = mean_deviation("line", inferred(variant="gentle", window=40, gamma1=2.0))
    assert 0.9 * none < gentle < 1.1 * none
    r = point_mass_trial(task, inferred(variant="gentle", window=40, gamma1=2.0)(task), PEOPLE[0], seed=7,
                         time_limit_s=12.0)
    assert r["mean_confidence"] > 0.1


def test_inferred_projection_is_no_nearer_the_path_than_the_operator():
    # the root cause (docs/piloting.md): open loop, Gamma(P s_user) is not closer to the true
    # path than s_user itself, so blending toward it cannot remove much deviation
    from app.pilot import projection_quality
    ratio = projection_quality(dict(variant="paper", window=150, components=3), tasks=("line",), people=3)
    assert ratio["line"] > 0.95
