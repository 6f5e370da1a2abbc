import numpy as np
import pytest

from assist import AssistConfig, ConstraintAssistant, OracleAssistant, StepResult

from assist_traces import distance_to, noisy_trace, path


def run(assistant, X):
    return [assistant.step(X[i], X[i + 1]) for i in range(len(X) - 1)]


def snapshot(a: ConstraintAssistant):
    k = a.kpca
    return (a.window.n, a.window.head, a.window.s.copy(), k.n, k._head, k._X.copy(), k._w.copy(),
            k.center.copy(), k.scale, dict(k.stats))


def same(x, y):
    return all(np.array_equal(p, q) if isinstance(p, np.ndarray) else p == q for p, q in zip(x, y))


@pytest.mark.parametrize("dim", [2, 3, 6])
def test_step_contract_in_any_dimension(dim):
    X = noisy_trace("arc", 120, dim=dim)
    a = ConstraintAssistant(AssistConfig(window=40, components=3), dim)
    results = run(a, X)
    keys = set(results[0].diagnostics)
    for i, r in enumerate(results):
        assert isinstance(r, StepResult)
        assert r.target.shape == r.projection.shape == (dim,)
        for c in (r.c1, r.c2, r.c3, r.confidence):
            assert 0.0 <= c <= 1.0 and not np.isnan(c)
        assert set(r.diagnostics) == keys  # stable columns for the tick record
        assert all(isinstance(v, float) for v in r.diagnostics.values())
        if i < 39:  # window not yet full: no assistance
            assert r.confidence == r.c1 == r.c3 == 0.0
            np.testing.assert_array_equal(r.target, X[i + 1])
    assert results[-1].confidence > 0
    assert np.isfinite(results[-1].diagnostics["d_t"])


def test_blend_is_eq_15():
    X = noisy_trace("semicircle", 200)
    a = ConstraintAssistant(AssistConfig(window=60, confidence="c3"), 2)
    for r, su in zip(run(a, X)[100:], X[101:]):
        assert r.c3 == pytest.approx(r.c1 * r.c2)
        assert r.confidence == r.c3
        np.testing.assert_allclose(r.target, (1 - r.c3) * su + r.c3 * r.projection, atol=1e-15)


def test_confidence_modes():
    X = noisy_trace("line", 150)
    out = {}
    for mode in ("none", "c1", "c3", "fixed"):
        cfg = AssistConfig(window=50, confidence=mode, fixed_confidence=0.4)
        out[mode] = run(ConstraintAssistant(cfg, 2), X)[-1]
    assert out["none"].confidence == 0.0
    np.testing.assert_array_equal(out["none"].target, X[-1])
    assert out["c1"].confidence == out["c1"].c1 > 0
    assert out["c3"].confidence == pytest.approx(out["c1"].c1 * out["c1"].c2)
    assert out["fixed"].confidence == 0.4


def test_c1_falls_with_d_t_and_c2_with_the_angle():
    X = noisy_trace("line", 150, noise=0.001)
    Y = noisy_trace("line", 150, noise=0.01)
    low = run(ConstraintAssistant(AssistConfig(window=50, gamma1=2.0), 2), X)[-1]
    high = run(ConstraintAssistant(AssistConfig(window=50, gamma1=2.0), 2), Y)[-1]
    assert low.diagnostics["d_t"] < high.diagnostics["d_t"]
    assert low.c1 == pytest.approx(np.exp(-2.0 * low.diagnostics["d_t"]))
    assert low.c1 > high.c1
    # the user asks to go sideways while the robot moved along x: theta = 90 degrees
    a = ConstraintAssistant(AssistConfig(window=30, gamma2=1.0), 2)
    for i in range(40):
        s = np.array([0.002 * i, 0.0]) + 0.0003 * np.sin(i)
        r = a.step(s, s + [0.0, 0.002])
    assert r.diagnostics["theta"] == pytest.approx(np.pi / 2, abs=0.05)
    assert r.c2 == pytest.approx(np.exp(-r.diagnostics["theta"]))


def test_no_motion_gives_no_assistance_and_no_nan():
    rng = np.random.default_rng(0)
    a = ConstraintAssistant(AssistConfig(window=30), 2)
    s = np.array([0.2, 0.1])
    for _ in range(60):  # robot and user both still: theta undefined, window collapsed
        r = a.step(s, s)
    assert r.confidence == r.c2 == r.c3 == 0.0
    assert np.isnan(r.diagnostics["theta"])
    np.testing.assert_array_equal(r.target, s)
    for _ in range(60):  # jitter below min_scale: still no assistance, all finite
        x = s + rng.normal(scale=1e-5, size=2)
        r = a.step(x, x)
        assert r.confidence == 0.0 and np.all(np.isfinite(r.target)) and np.all(np.isfinite(r.projection))


@pytest.mark.parametrize("bad, arg", [
    ((np.array([np.nan, 0.0]), np.zeros(2)), "state"),
    ((np.zeros(2), np.array([0.0, np.inf])), "user_next_state"),
    ((np.zeros(3), np.zeros(2)), "state"),
    ((np.zeros(2), np.zeros((2, 1))), "user_next_state"),
    (("ab", np.zeros(2)), "state"),
    ((None, np.zeros(2)), "state"),
])
def test_bad_input_raises_naming_the_argument_and_changes_nothing(bad, arg):
    X = noisy_trace("arc", 80)
    a = ConstraintAssistant(AssistConfig(window=30), 2)
    run(a, X)
    before = snapshot(a)
    with pytest.raises(ValueError, match=arg):
        a.step(*bad)
    assert same(before, snapshot(a))
    ok = ConstraintAssistant(AssistConfig(window=30), 2)
    run(ok, X)
    np.testing.assert_array_equal(a.step(X[5], X[6]).target, ok.step(X[5], X[6]).target)


def test_bad_dim_is_rejected():
    with pytest.raises(ValueError, match="dim"):
        ConstraintAssistant(AssistConfig(), 0)


def test_reset_forgets_the_window():
    X = noisy_trace("line", 100)
    a = ConstraintAssistant(AssistConfig(window=30), 2)
    first = run(a, X)
    a.reset()
    again = run(a, X)
    np.testing.assert_array_equal(first[-1].target, again[-1].target)
    a.reset()
    r = a.step(X[0], X[1])
    assert r.confidence == 0.0 and r.diagnostics["window_fill"] == pytest.approx(1 / 30)


@pytest.mark.parametrize("kind, components, bound", [
    ("line", 3, 0.6), ("arc", 3, 0.6), ("semicircle", 3, 0.9),
    ("line", "auto", 0.6), ("arc", "auto", 0.6), ("semicircle", "auto", 0.95),
])
def test_projection_denoises_toward_the_path(kind, components, bound):
    """Gamma(P s_user) is closer to the true path than s_user (measured: 0.41, 0.33, 0.70
    at D = 3 and 0.41, 0.33, 0.85 with automatic D)."""
    P = path(kind, 4000) + 0.3
    X = noisy_trace(kind, 600, noise=0.004)
    res = run(ConstraintAssistant(AssistConfig(window=150, components=components), 2), X)[150:]
    proj = np.array([r.projection for r in res])
    ratio = distance_to(P, proj).mean() / distance_to(P, X[151:]).mean()
    assert ratio < bound


def test_max_confidence_caps_c():
    X = noisy_trace("line", 150, noise=0.0005)
    free = run(ConstraintAssistant(AssistConfig(window=50), 2), X)[-1]
    capped = run(ConstraintAssistant(AssistConfig(window=50, variant="capped"), 2), X)[-1]
    assert free.confidence > 0.5
    assert capped.confidence == 0.5
    np.testing.assert_allclose(capped.projection, free.projection)


@pytest.mark.parametrize("kind", ["line", "semicircle"])
def test_normal_only_removes_the_along_motion_part(kind):
    X = noisy_trace(kind, 200)
    full = run(ConstraintAssistant(AssistConfig(window=50), 2), X)
    normal = run(ConstraintAssistant(AssistConfig(window=50, normal_only=True), 2), X)
    along_parts = []
    for j in range(150, 199):  # result j: s = X[j], s_user = X[j + 1], window X[j-49..j]
        along = X[j] - X[j - 5]  # the recent motion: newest entry minus the one M/10 back
        t = along / np.linalg.norm(along)
        corr_full, corr_norm = full[j].target - X[j + 1], normal[j].target - X[j + 1]
        assert abs(corr_norm @ t) < 1e-12
        np.testing.assert_allclose(corr_norm, corr_full - (corr_full @ t) * t, atol=1e-12)
        along_parts.append(abs(corr_full @ t))
    assert max(along_parts) > 1e-5  # so the removal above did something


def test_spacing_keeps_the_window_from_collapsing_when_stalled():
    X = noisy_trace("line", 200, noise=0.0005)
    a = ConstraintAssistant(AssistConfig(window=40, spacing_m=0.001), 2)
    run(a, X)
    spread = a.kpca.window_spread()
    last = a.kpca.states[-1]
    for _ in range(100):  # the robot stalls: no new entries, the window keeps its extent
        r = a.step(last, last)
        assert r.diagnostics["pushed"] == 0.0
    assert a.kpca.window_spread() == pytest.approx(spread)
    gaps = np.linalg.norm(np.diff(a.kpca.states, axis=0), axis=1)
    assert gaps.min() >= 0.001
    plain = ConstraintAssistant(AssistConfig(window=40), 2)
    run(plain, X)
    for _ in range(100):
        plain.step(X[-1], X[-1])
    assert plain.kpca.window_spread() < 1e-9 < spread


def test_auto_components_picks_within_bounds_and_reports_it():
    X = noisy_trace("semicircle", 300)
    res = run(ConstraintAssistant(AssistConfig(window=100, components="auto", max_components=5), 2), X)
    ds = {r.diagnostics["n_components"] for r in res[100:]}
    assert ds <= {1.0, 2.0, 3.0, 4.0, 5.0} and ds


# ---------------------------------------------------------------- oracle
def line_project(s):
    # the x axis: closest point and unit tangent
    return np.array([s[0], 0.0]), np.array([1.0, 0.0])


def test_oracle_fixed_blends_toward_the_true_path_from_the_first_tick():
    o = OracleAssistant(line_project, AssistConfig(confidence="fixed", fixed_confidence=0.6), 2)
    r = o.step([0.0, 0.1], [0.01, 0.1])
    np.testing.assert_allclose(r.projection, [0.01, 0.0])
    np.testing.assert_allclose(r.target, [0.01, 0.04])
    assert r.confidence == 0.6


def test_oracle_cap_and_normal_only():
    def diag_project(s):  # the line y = x
        p = np.full(2, s.sum() / 2)
        return p, np.array([1.0, 1.0]) / np.sqrt(2)
    cfg = AssistConfig(confidence="fixed", fixed_confidence=0.9, max_confidence=0.5, normal_only=True)
    o = OracleAssistant(diag_project, cfg, 2)
    su = np.array([0.2, 0.0])
    r = o.step([0.19, 0.0], su)
    assert r.confidence == 0.5
    np.testing.assert_allclose(r.target, su + 0.5 * (np.array([0.1, 0.1]) - su))
    # normal-only against an offset projection: the tangential part is dropped
    def shifted(s):
        return np.array([s[0] + 0.05, 0.0]), np.array([1.0, 0.0])
    o2 = OracleAssistant(shifted, AssistConfig(confidence="fixed", fixed_confidence=1.0, normal_only=True), 2)
    r2 = o2.step([0.0, 0.1], [0.0, 0.1])
    np.testing.assert_allclose(r2.target, [0.0, 0.0], atol=1e-15)


def test_oracle_c1_waits_for_the_window_and_uses_true_distances():
    cfg = AssistConfig(window=10, confidence="c1", gamma1=5.0)
    o = OracleAssistant(line_project, cfg, 2)
    for i in range(9):
        r = o.step([0.01 * i, 0.002], [0.01 * (i + 1), 0.002])
        assert r.confidence == 0.0
    r = o.step([0.09, 0.002], [0.1, 0.002])
    assert r.diagnostics["d_t"] == pytest.approx(10 * 0.002)
    assert r.confidence == pytest.approx(np.exp(-5.0 * 0.02))


def test_oracle_rejects_bad_input_and_bad_projections():
    o = OracleAssistant(line_project, AssistConfig(confidence="fixed", fixed_confidence=0.5), 2)
    with pytest.raises(ValueError, match="user_next_state"):
        o.step([0.0, 0.0], [np.nan, 0.0])
    bad = OracleAssistant(lambda s: (np.array([np.nan, 0.0]), np.array([1.0, 0.0])), AssistConfig(), 2)
    with pytest.raises(ValueError, match="project"):
        bad.step([0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="project"):
        OracleAssistant("not callable", AssistConfig(), 2)
