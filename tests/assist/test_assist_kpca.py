"""The incremental routes against a fresh exact eigendecomposition of the same window."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import eigh
from sklearn.decomposition import KernelPCA

from assist import Kernel, MovingWindowKPCA
from assist_traces import noisy_trace

POLY = Kernel("poly", 3, 1.0, 1.0)
RBF = Kernel("rbf", gamma=0.5)


def reference(k: MovingWindowKPCA, queries: np.ndarray, D: int):
    """Exact KPCA of k's current window (same normalisation), written out from eq. 4-9."""
    Z = k.normalised(k.states)
    Zq = k.normalised(queries)
    K = k.kernel(Z, Z)
    n = len(Z)
    H = np.eye(n) - 1.0 / n
    G = H @ K @ H
    w, U = eigh(G)
    w, U = w[::-1][:D], U[:, ::-1][:, :D]
    alpha = U / np.sqrt(np.maximum(w, 1e-300))
    Kq = k.kernel(Zq, Z)
    Kqc = Kq - Kq.mean(1, keepdims=True) - K.mean(0)[None, :] + K.mean()
    scores = Kqc @ alpha
    coeffs = scores @ alpha.T              # P phi(x) on the centred window features
    return w, scores, coeffs


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def sign_aligned(a, ref):
    s = np.sign((a * ref).sum(0))
    return a * np.where(s == 0, 1, s)


def check_against_exact(k, queries, D, tol=1e-8):
    w, sc, coeffs = reference(k, queries, D)
    np.testing.assert_array_less(rel(k.eigenvalues[:D], w), tol)
    got = k.scores(queries, D)
    assert rel(sign_aligned(got, sc), sc) < tol
    if k.route == "explicit":
        P = k.kernel.features(k.normalised(k.states))
        assert rel(k.projection_features(queries, D), coeffs @ (P - P.mean(0))) < tol
    else:
        assert rel(k.projection_coefficients(queries, D), coeffs) < tol
    # the window's own scores too (the pre-image is fitted on them)
    Zw = k.window_scores(D)
    _, scw, _ = reference(k, k.states, D)
    assert rel(sign_aligned(Zw, scw), scw) < tol


@pytest.mark.parametrize("kind", ["line", "arc", "semicircle"])
@pytest.mark.parametrize("route, kernel, dim", [
    ("gram", POLY, 2), ("gram", RBF, 2), ("gram", RBF, 3),
    ("explicit", POLY, 2), ("explicit", POLY, 3), ("explicit", POLY, 6),
])
def test_hundreds_of_pushes_match_exact(kind, route, kernel, dim):
    X = noisy_trace(kind, 420, dim=dim, seed=3)
    k = MovingWindowKPCA(kernel, dim, 120, 3, route=route, resolve_every=10**9)
    for i, x in enumerate(X):
        k.push(x)
        if i in (10, 60, 119, 250, 419):  # while filling, just full, and long after
            check_against_exact(k, X[max(0, i - 8): i + 1], 3)
    # exact solves only while the window is tiny, plus (explicit route) at renormalisations
    extra = k.stats["renormalisations"] if route == "explicit" else 0
    assert k.stats["resolves"] <= max(24, 2 * (k.n_track + k.oversample)) + extra
    assert k.stats["guard_resolves"] == 0


def test_sklearn_kernel_pca_agrees():
    X = noisy_trace("semicircle", 400, seed=5)
    for kernel, sk in [(POLY, dict(kernel="poly", degree=3, gamma=1.0, coef0=1.0)),
                       (RBF, dict(kernel="rbf", gamma=0.5))]:
        for route in ("gram", "explicit") if kernel is POLY else ("gram",):
            k = MovingWindowKPCA(kernel, 2, 150, 3, route=route)
            for x in X:
                k.push(x)
            Z = k.normalised(k.states)
            ref = KernelPCA(n_components=3, eigen_solver="dense", **sk).fit(Z)
            q = X[-20:]
            np.testing.assert_array_less(rel(k.eigenvalues, ref.eigenvalues_), 1e-8)
            want = ref.transform(k.normalised(q))
            assert rel(sign_aligned(k.scores(q, 3), want), want) < 1e-8


def swapping_trace(n=300, seed=0):
    """Zero-mean cloud whose x spread shrinks while its y spread grows: components of the
    two (near) symmetry classes trade places, so the sorted eigenvectors jump."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    return rng.normal(size=(n, 2)) * np.c_[1.0 - 0.7 * t, 0.3 + 0.7 * t]


def exact_vectors(k, D):
    """Top-D eigenvectors of the centred Gram matrix of k's window, oldest state first."""
    Z = k.normalised(k.states)
    n = len(Z)
    H = np.eye(n) - 1.0 / n
    w, U = eigh(H @ k.kernel(Z, Z) @ H)
    return U[:, ::-1][:, :D]


@pytest.mark.parametrize("route, kernel", [("gram", POLY), ("gram", RBF), ("explicit", POLY)])
def test_exact_across_component_crossings(route, kernel):
    X = swapping_trace()
    k = MovingWindowKPCA(kernel, 2, 60, 3, route=route, normalize=False, resolve_every=10**9)
    crossings, prev = 0, None
    for i, x in enumerate(X):
        k.push(x)
        if i < 60:
            continue
        w, sc, _ = reference(k, X[i - 3: i + 1], 4)
        assert rel(k.eigenvalues, w[:3]) < 1e-8, i
        gap = np.min(np.abs(np.diff(w))) / w[0]
        if gap > 1e-3:  # single components are well defined only away from a crossing
            assert rel(sign_aligned(k.scores(X[i - 3: i + 1], 3), sc[:, :3]), sc[:, :3]) < 1e-7, i
        U = exact_vectors(k, 3)
        if prev is not None:
            # the window slid by one: compare the overlapping states' coefficients
            overlap = np.abs(U[:-1].T @ prev[1:])
            crossings += int(np.any(np.argmax(overlap, axis=1) != np.arange(3)))
        prev = U
    assert crossings >= 1  # the trace really makes components trade places
    assert k.stats["guard_resolves"] == 0


@st.composite
def random_windows(draw):
    dim = draw(st.integers(1, 4))
    window = draw(st.integers(5, 30))
    pushes = draw(st.integers(window, 3 * window))
    if draw(st.booleans()):
        kernel = Kernel("poly", draw(st.integers(1, 4)), draw(st.floats(0.3, 3.0)), draw(st.floats(0.0, 2.0)))
    else:
        kernel = Kernel("rbf", gamma=draw(st.floats(0.1, 3.0)))
    seed = draw(st.integers(0, 2**31 - 1))
    scale = draw(st.floats(1e-3, 1e3))
    drift = draw(st.floats(0.0, 0.2))
    return dim, window, pushes, kernel, seed, scale, drift


@settings(max_examples=40, deadline=None)
@given(random_windows())
def test_property_incremental_equals_exact_on_random_windows(case):
    dim, window, pushes, kernel, seed, scale, drift = case
    rng = np.random.default_rng(seed)
    # a random walk with drift, in any unit: the normalisation must make it irrelevant
    X = scale * (np.cumsum(rng.normal(size=(pushes, dim)), 0) * 0.1 + drift * np.arange(pushes)[:, None])
    routes = ["gram"] + (["explicit"] if kernel.has_features else [])
    models = [MovingWindowKPCA(kernel, dim, window, 3, route=r, resolve_every=10**9) for r in routes]
    for x in X:
        for m in models:
            m.push(x)
    q = X[-3:] + scale * 0.05 * rng.normal(size=(3, dim))
    for m in models:
        w, _, coeffs = reference(m, q, min(window - 1, 6))
        live = w > 1e-9 * w[0]
        D = min(3, int(live.sum()))
        if D == 0:
            continue
        assert rel(m.eigenvalues[:D], w[:D]) < 1e-8
        # projections onto the top-D space are well defined when lambda_D is apart from lambda_{D+1}
        gap = (w[D - 1] - (w[D] if D < len(w) else 0.0)) / w[0]
        _, _, coeffs = reference(m, q, D)
        if m.route == "explicit":
            P = m.kernel.features(m.normalised(m.states))
            err = rel(m.projection_features(q, D), coeffs @ (P - P.mean(0)))
        else:
            err = rel(m.projection_coefficients(q, D), coeffs)
        assert err < 1e-8 / min(1.0, max(gap, 1e-6)) * 10


def test_window_fills_then_slides_with_the_newest_state_last():
    k = MovingWindowKPCA(POLY, 2, 5, 2)
    for i in range(8):
        k.push([i, 0.5 * i])
        assert k.n == min(i + 1, 5) and k.full == (i >= 4)
    np.testing.assert_array_equal(k.states[:, 0], [3, 4, 5, 6, 7])


@pytest.mark.parametrize("route", ["gram", "explicit"])
def test_scheduled_resolve_and_renormalisation(route):
    X = noisy_trace("line", 500)
    k = MovingWindowKPCA(POLY, 2, 50, 3, route=route, resolve_every=100)
    for x in X:
        k.push(x)
    assert k.stats["resolves"] >= (500 - 26) // 100
    # the frozen normalisation follows the window within the tolerance
    mean = k.states.mean(0)
    spread = np.sqrt(((k.states - mean) ** 2).sum(1).mean())
    assert np.linalg.norm(mean - k.center) <= 0.25 * k.scale + 1e-12
    assert 1 / 1.25 - 1e-9 <= spread / k.scale <= 1.25 + 1e-9
    assert k.stats["renormalisations"] > 3  # the line moved far beyond the first window


def test_drift_guard_resolves_when_the_iteration_cannot_converge():
    X = noisy_trace("arc", 200)
    k = MovingWindowKPCA(RBF, 2, 60, 3, route="gram", max_iter=0, resolve_every=10**9)
    for x in X:
        k.push(x)
    assert k.stats["guard_resolves"] > 0  # one Rayleigh-Ritz step is not enough here
    check_against_exact(k, X[-5:], 3)     # ... and the guard kept the answer exact


def test_gram_route_recovers_from_a_corrupted_subspace():
    X = noisy_trace("semicircle", 200)
    k = MovingWindowKPCA(RBF, 2, 60, 3, route="gram", resolve_every=10**9)
    for x in X[:150]:
        k.push(x)
    rng = np.random.default_rng(0)
    k._Q = np.linalg.qr(k._Q + 1e-3 * rng.normal(size=k._Q.shape))[0]  # simulated drift
    k._GQ = k._gmul(k._Q)
    for x in X[150:]:
        k.push(x)
    check_against_exact(k, X[-5:], 3)


def test_kpca_rejects_bad_states_and_settings():
    k = MovingWindowKPCA(POLY, 2, 10, 2)
    with pytest.raises(ValueError, match="x"):
        k.push([np.nan, 1.0])
    with pytest.raises(ValueError, match="shape"):
        k.push([1.0, 2.0, 3.0])
    assert k.n == 0
    with pytest.raises(ValueError, match="explicit"):
        MovingWindowKPCA(RBF, 2, 10, 2, route="explicit")
    with pytest.raises(ValueError, match="route"):
        MovingWindowKPCA(POLY, 2, 10, 2, route="fast")
    with pytest.raises(ValueError, match="coef0"):
        Kernel("poly", 3, 1.0, -1.0).features(np.zeros((1, 2)))


def test_auto_route_by_kernel():
    assert MovingWindowKPCA(POLY, 2, 10, 2).route == "explicit"
    assert MovingWindowKPCA(RBF, 2, 10, 2).route == "gram"
    assert MovingWindowKPCA(Kernel("poly", 3, 1.0, -0.5), 2, 10, 2).route == "gram"


@pytest.mark.parametrize("dim", [1, 2, 3, 6])
@pytest.mark.parametrize("coef0", [0.0, 0.5, 1.0])
def test_explicit_features_reproduce_the_kernel(dim, coef0, rng):
    k = Kernel("poly", 3, 0.7, coef0)
    X, Y = rng.normal(size=(6, dim)), rng.normal(size=(5, dim))
    np.testing.assert_allclose(k.features(X) @ k.features(Y).T, k(X, Y), rtol=1e-12, atol=1e-12)
    from math import comb
    assert k.n_features(dim) == (comb(dim + 2, 3) if coef0 == 0 else comb(dim + 3, 3))


@pytest.mark.parametrize("route", ["gram", "explicit", "exact"])
def test_extend_equals_pushing_then_continues_incrementally(route):
    X = noisy_trace("arc", 200)
    bulk = MovingWindowKPCA(POLY, 2, 60, 3, route=route)
    bulk.extend(X[:150])
    np.testing.assert_array_equal(bulk.states, X[90:150])
    check_against_exact(bulk, X[140:150], 3)
    for x in X[150:]:
        bulk.push(x)
    check_against_exact(bulk, X[-5:], 3)
    with pytest.raises(ValueError, match="states"):
        bulk.extend(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        bulk.extend(np.full((3, 2), np.nan))
    np.testing.assert_array_equal(bulk.states, X[140:200])
