"""The simulated rating model: direction of each effect, ranges, and felt assistance."""
from types import SimpleNamespace

import numpy as np
import pytest

from study.rating import Rater, accuracy, felt_assistance

LIKERT = {"kind": "likert", "column": "rating_intelligence", "points": 7}
TLX = {"kind": "nasa_tlx", "scales": [{"column": f"tlx_{n}", "min": 0, "max": 100} for n in
                                      ("mental", "physical", "temporal", "performance", "effort", "frustration")]}


def spec(items=(LIKERT,), limit=60.0):
    return SimpleNamespace(questionnaire=list(items), time_limit_s=limit)


def mean_rating(dev_m, felt, n=400, duration=10.0, goal=True, seed=0):
    rng = np.random.default_rng(seed)
    r = Rater()
    summ = {"mean_deviation_m": dev_m, "duration_s": duration, "goal_reached": goal}
    return np.mean([r.answers(spec(), summ, felt, rng)["rating_intelligence"] for _ in range(n)])


def test_lower_deviation_rates_higher():
    assert mean_rating(0.001, 0.3) > mean_rating(0.005, 0.3) + 0.5
    assert mean_rating(0.005, 0.3) > mean_rating(0.012, 0.3) + 0.5


def test_felt_assistance_raises_rating_only_when_the_trial_goes_well():
    assert mean_rating(0.0005, 0.8) > mean_rating(0.0005, 0.0) + 0.5     # acts and helps
    assert mean_rating(0.015, 0.8) < mean_rating(0.015, 0.0) - 0.5       # acts and fights


def test_missing_the_goal_and_slowness_lower_the_rating():
    assert mean_rating(0.003, 0.2, goal=False) < mean_rating(0.003, 0.2) - 0.5
    assert mean_rating(0.003, 0.2, duration=55) < mean_rating(0.003, 0.2, duration=5) - 0.5


def test_answers_stay_in_range_for_extreme_inputs():
    rng = np.random.default_rng(1)
    r = Rater(leniency=3.0, tlx_leniency=-50)
    for dev in (0.0, 1.0, float("nan"), None):
        for felt in (0.0, 1.0, 7.0, -1.0):
            a = r.answers(spec((LIKERT, TLX)), {"mean_deviation_m": dev, "duration_s": 1e6}, felt, rng)
            assert 1 <= a["rating_intelligence"] <= 7 and isinstance(a["rating_intelligence"], int)
            for s in TLX["scales"]:
                v = a[s["column"]]
                assert 0 <= v <= 100 and v % 5 == 0


def test_tlx_frustration_rises_when_the_robot_fights():
    rng = np.random.default_rng(2)
    summ = {"mean_deviation_m": 0.015, "duration_s": 20.0, "goal_reached": True}
    fights = np.mean([Rater().answers(spec((TLX,)), summ, 0.9, rng)["tlx_frustration"] for _ in range(200)])
    calm = np.mean([Rater().answers(spec((TLX,)), summ, 0.0, rng)["tlx_frustration"] for _ in range(200)])
    assert fights > calm + 15


def test_accuracy_reference_points():
    assert accuracy(0.0) == 1.0
    assert accuracy(0.005) == pytest.approx(0.0)
    assert accuracy(1.0) == -2.0 and accuracy(None) == -2.0


def rec(s, su, tg, paused=0):
    return {"s_0": s[0], "s_1": s[1], "s_user_0": su[0], "s_user_1": su[1],
            "target_0": tg[0], "target_1": tg[1], "paused": paused}


def test_felt_assistance_is_the_share_of_the_step_changed():
    untouched = [rec((0, 0), (0.001, 0), (0.001, 0))]
    assert felt_assistance(untouched, 2) == 0.0
    halved = [rec((0, 0), (0.002, 0), (0.002, 0.001))]       # changed by half the step
    assert felt_assistance(halved, 2) == pytest.approx(0.5)
    reversed_ = [rec((0, 0), (0.001, 0), (-0.005, 0))]       # capped at 1
    assert felt_assistance(reversed_, 2) == 1.0
    # paused ticks and ticks without motion do not count
    mixed = halved + [rec((0, 0), (0.001, 0), (0.0, 0.0), paused=1), rec((0, 0), (0, 0), (0.1, 0))]
    assert felt_assistance(mixed, 2) == pytest.approx(0.5)
    assert felt_assistance([], 2) == 0.0


def test_rater_sample_is_reproducible_and_varies_between_people():
    a = Rater.sample(np.random.default_rng([0, 1]))
    b = Rater.sample(np.random.default_rng([0, 1]))
    c = Rater.sample(np.random.default_rng([0, 2]))
    assert a == b and a != c
