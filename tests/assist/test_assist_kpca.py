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
    alpha = U / np.sqrt(w)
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
    assert k.stats["resolves"] <= 24 + extra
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
