"""The task library and the paper's deviation metric, on analytic cases."""
import math

import numpy as np
import pytest

from study.tasks import PLANAR_FRAME, TASKS, deviation_stats, get_task

PLANAR = ["line", "arc", "semicircle", "line_to_line", "line_to_sine", "practice"]


def test_library_names_and_dims():
    assert set(TASKS) == set(PLANAR) | {"board_wipe", "door_arc"}
    for name in PLANAR:
        assert get_task(name).dim == 2
    assert get_task("board_wipe").dim == 3 and get_task("door_arc").dim == 3


def test_unknown_task_names_the_choices():
    with pytest.raises(ValueError, match="unknown task 'circle'.*semicircle"):
        get_task("circle")


@pytest.mark.parametrize("name", list(TASKS))
def test_polyline_runs_start_to_goal_densely_on_the_path(name):
    t = TASKS[name]
    assert t.polyline.shape[1] == t.dim
    np.testing.assert_allclose(t.polyline[0], t.start, atol=1e-12)
    np.testing.assert_allclose(t.polyline[-1], t.goal, atol=1e-12)
    steps = np.linalg.norm(np.diff(t.polyline, axis=0), axis=1)
    assert steps.max() <= 0.0021
    assert abs(steps.sum() - t.length) < 1e-3      # chords of an arc are slightly shorter
    assert max(t.deviation(p) for p in t.polyline) < 1e-9
    assert t.time_limit_s > t.length / 0.08 and t.goal_tolerance_m > 0


@pytest.mark.parametrize("name", list(TASKS))
def test_frame_round_trip_and_orthonormal(name):
    t = TASKS[name]
    np.testing.assert_allclose(t.frame.axes.T @ t.frame.axes, np.eye(t.dim), atol=1e-12)
    rng = np.random.default_rng(1)
    for s in rng.normal(scale=0.2, size=(20, t.dim)):
        np.testing.assert_allclose(t.from_world(t.to_world(s)), s, atol=1e-12)


def test_planar_frame_is_in_front_of_the_arm_and_horizontal():
    # task y points away from the participant (world +x), task x to the right (world -y)
    np.testing.assert_allclose(PLANAR_FRAME.to_world([0, 1]) - PLANAR_FRAME.to_world([0, 0]), [1, 0, 0])
    np.testing.assert_allclose(PLANAR_FRAME.to_world([1, 0]) - PLANAR_FRAME.to_world([0, 0]), [0, -1, 0])
    for name in PLANAR:
        w = np.array([TASKS[name].to_world(p) for p in TASKS[name].polyline])
        assert np.all(w[:, 0] > 0.25) and np.all(w[:, 0] < 0.6)     # in front of the base
        assert np.all(np.abs(w[:, 1]) <= 0.26) and np.allclose(w[:, 2], 0.10)


def test_line_deviation_is_the_normal_offset():
    t = get_task("line")        # (-0.2, 0) -> (0.2, 0)
    assert t.deviation([0.05, 0.03]) == pytest.approx(0.03, abs=1e-15)
    assert t.deviation([-0.1, -0.07]) == pytest.approx(0.07, abs=1e-15)
    # beyond the ends only the normal component counts
    assert t.deviation([0.35, 0.02]) == pytest.approx(0.02, abs=1e-15)
    assert t.deviation([-0.5, 0.0]) == pytest.approx(0.0, abs=1e-15)
    p, tan, sigma = t.closest([0.05, 0.03])
    np.testing.assert_allclose(p, [0.05, 0.0]); np.testing.assert_allclose(tan, [1, 0])
    assert sigma == pytest.approx(0.25)


def test_semicircle_deviation_is_radial_and_tangent_is_perpendicular():
    t = get_task("semicircle")  # centre (0, -0.06), R 0.12, over the top, left to right
    c, R = np.array([0.0, -0.06]), 0.12
    for ang in np.linspace(0.05, math.pi - 0.05, 9):
        for r in (0.0, 0.05, 0.11, 0.15, 0.3):
            s = c + r * np.array([math.cos(ang), math.sin(ang)])
            assert t.deviation(s) == pytest.approx(abs(R - r), abs=1e-12)
            p, tan, sigma = t.closest(s)
            if r > 0:     # at the centre every point is closest
                assert abs(np.dot(tan, s - c)) < 1e-12            # tangent normal to the radius
                assert sigma == pytest.approx(R * (math.pi - ang), abs=1e-12)
    # clockwise over the top: at the apex the tangent points to +x
    np.testing.assert_allclose(t.closest([0.0, 0.2])[1], [1, 0], atol=1e-12)
    assert t.length == pytest.approx(math.pi * R)


def test_arc_deviation_matches_circle_geometry():
    t = get_task("arc")
    R = 0.6
    c = np.array([0.0, -R * math.cos(math.asin(0.2 / R))])
    for s in ([0.0, 0.05], [0.1, -0.02], [-0.15, 0.03]):
        assert t.deviation(s) == pytest.approx(abs(np.linalg.norm(np.array(s) - c) - R), abs=1e-12)


def test_corner_of_line_to_line():
    t = get_task("line_to_line")    # (-0.15,-0.12) -> (0.1,-0.12) -> (0.1, 0.13)
    assert t.deviation([0.0, -0.10]) == pytest.approx(0.02)      # near the first leg
    assert t.deviation([0.13, 0.0]) == pytest.approx(0.03)       # near the second leg
    # outside the corner the closest point is the corner itself
    assert t.deviation([0.13, -0.16]) == pytest.approx(0.05)
    assert t.closest([0.13, 0.0])[2] == pytest.approx(0.25 + 0.12)


def test_line_to_sine_lobes_alternate():
    t = get_task("line_to_sine")
    assert t.deviation([0.0, 0.05]) == pytest.approx(0.0, abs=1e-12)    # top of lobe 1
    assert t.deviation([0.1, -0.05]) == pytest.approx(0.0, abs=1e-12)   # bottom of lobe 2
    assert t.deviation([0.2, 0.05]) == pytest.approx(0.0, abs=1e-12)    # top of lobe 3
    assert t.deviation([-0.15, 0.01]) == pytest.approx(0.01)
    assert t.length == pytest.approx(0.2 + 3 * math.pi * 0.05)


def test_3d_deviation_counts_out_of_plane_offset():
    t = get_task("door_arc")        # centre (0, -0.05, 0), R 0.2, in the u-v plane
    s = np.array([0.2 * math.cos(0.5), -0.05 + 0.2 * math.sin(0.5), 0.03])
    assert t.deviation(s) == pytest.approx(0.03, abs=1e-12)
    s2 = np.array([0.25 * math.cos(0.5), -0.05 + 0.25 * math.sin(0.5), 0.04])
    assert t.deviation(s2) == pytest.approx(math.hypot(0.05, 0.04), abs=1e-12)
    # the tilted board is tilted: its normal is not vertical
    n = get_task("board_wipe").frame.axes[:, 2]
    assert abs(n[2]) == pytest.approx(math.cos(math.pi / 6))


def test_done_uses_goal_tolerance():
    t = get_task("semicircle")
    assert t.done(t.goal) and t.done(t.goal + [0.0, t.goal_tolerance_m * 0.99])
    assert not t.done(t.goal + [t.goal_tolerance_m * 1.01, 0.0])
    assert not t.done(t.start)


def test_deviation_stats_mean_and_max():
    t = get_task("line")
    states = [[-0.1, 0.01], [0.0, -0.03], [0.1, 0.02]]
    mean, mx = deviation_stats(t, states)
    assert mean == pytest.approx(0.02) and mx == pytest.approx(0.03)
    with pytest.raises(ValueError, match="no states"):
        deviation_stats(t, [])


def test_bad_states_are_rejected_with_a_clear_message():
    t = get_task("line")
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        t.deviation([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite"):
        t.done([float("nan"), 0.0])


def test_restricted_closest_search_stays_in_range():
    t = get_task("line_to_sine")
    # the start of the line is closest globally, but the search is held to [0.3, 0.4]
    _, _, sigma = t.closest(t.start, 0.3, 0.4)
    assert 0.3 - 1e-12 <= sigma <= 0.4 + 1e-12


from hypothesis import given, settings, strategies as st   # noqa: E402


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(TASKS)), data=st.data())
def test_deviation_agrees_with_a_dense_polyline_search(name, data):
    """Against brute force: never more than the distance to any path sample, and equal
    to the polyline distance wherever the closest point is inside the path."""
    t = TASKS[name]
    s = np.array(data.draw(st.lists(st.floats(-0.4, 0.4), min_size=t.dim, max_size=t.dim)))
    dense = np.linalg.norm(t.polyline - s, axis=1)
    dev = t.deviation(s)
    assert 0.0 <= dev <= dense.min() + 1e-12
    p, tan, sigma = t.closest(s)
    assert abs(np.linalg.norm(tan) - 1.0) < 1e-12 and 0.0 <= sigma <= t.length
    if 1e-9 < sigma < t.length - 1e-9:
        # inside the path dev is the exact distance; the nearest 2 mm sample is <= 1 mm further
        assert np.linalg.norm(s - p) == pytest.approx(dev, abs=1e-12)
        assert dense.min() <= dev + 1e-3 + 1e-12
        np.testing.assert_allclose(t.point_at(sigma), p, atol=1e-12)
