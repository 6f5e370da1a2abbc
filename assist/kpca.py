"""Moving-window kernel PCA (eq. 4-9) with three interchangeable routes.

* ``exact``: eigendecomposition of the centred Gram matrix at every push (the reference).
* ``gram``: the Gram matrix is kept per ring-buffer slot; a push replaces one row and
  column, which changes the centred Gram matrix G by a symmetric rank-2 term. The tracked
  eigenpairs (top D plus a few guard components) are updated by Rayleigh-Ritz on
  span(Q, update directions), then refined by residual expansion (block Davidson) until
  the relative residual is below ``tol``: O(M^2 b) per push, no O(M^3) factorisation.
* ``explicit``: polynomial kernel with coef0 >= 0 only. Centred KPCA is the PCA of the
  explicit features; their sum and scatter change by one rank-one add and one rank-one
  remove per push, independent of M, and the F x F scatter is diagonalised.

States are normalised (centre, isotropic RMS scale) before the kernel. The normalisation
is frozen between refreshes so that incremental updates stay exact; it is refreshed, with
an exact re-solve, when the window's own centre or scale has drifted by more than
``renorm_tol`` (checked in O(d) per push from running sums). An exact re-solve also runs
every ``resolve_every`` pushes and whenever the residual check fails (drift guard).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import eigh

from .checks import as_state
from .kernels import Kernel

ROUTES = ("auto", "exact", "gram", "explicit")
_EXACT_BELOW = 24  # tiny windows while filling: an exact solve is cheaper than iterating


class MovingWindowKPCA:
    """Window of the last ``window`` states, top ``n_track`` kernel principal components.

    Eigenvalues are those of the centred Gram matrix G = H K H (not divided by M).
    Scores of a query x are <v_l, phi(x) - mean phi> (eq. 6-7), with unit v_l.
    """

    def __init__(self, kernel: Kernel, dim: int, window: int, n_track: int, *,
                 route: str = "auto", normalize: bool = True, renorm_tol: float = 0.25,
                 resolve_every: int | None = None, tol: float = 1e-10, oversample: int = 10,
                 max_iter: int = 30):
        if route not in ROUTES:
            raise ValueError(f"route: expected one of {ROUTES}, got {route!r}")
        if window < 2 or n_track < 1:
            raise ValueError(f"window must be >= 2 and n_track >= 1, got {window}, {n_track}")
        if route == "auto":
            route = "explicit" if kernel.has_features and kernel.n_features(dim) <= 400 else "gram"
        if route == "explicit" and not kernel.has_features:
            raise ValueError("route: 'explicit' needs the polynomial kernel with coef0 >= 0")
        self.kernel, self.dim, self.window, self.route = kernel, int(dim), int(window), route
        self.n_track = int(n_track)
        self.normalize, self.renorm_tol, self.tol = bool(normalize), float(renorm_tol), float(tol)
        self.resolve_every = int(resolve_every or window)
        self.oversample, self.max_iter = int(oversample), int(max_iter)
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        M, d = self.window, self.dim
        self._X = np.zeros((M, d))          # raw states per ring slot
        self._n = 0                          # states held
        self._head = 0                       # slot the next push writes
        self._sum = np.zeros(d)              # running sums for the drift check
        self._sumsq = 0.0
        self.center, self.scale = np.zeros(d), 1.0
        self._since_resolve = 0
        self.stats = {"pushes": 0, "resolves": 0, "renormalisations": 0, "guard_resolves": 0,
                      "iterations": 0, "residual": 0.0}
        self._w = np.zeros(0)                # tracked eigenvalues, descending
        self._Q = np.zeros((0, 0))           # gram/exact: eigenvectors over slots
        self._GQ = np.zeros((0, 0))
        self._K = np.zeros((M, M)) if self.route != "explicit" else None
        self._r = np.zeros(0)                # row means of K
        self._dQ = np.zeros((0, 0))          # last change of the top eigenvectors
        if self.route == "explicit":
            F = self.kernel.n_features(d)
            self._Phi = np.zeros((M, F))
            self._s1, self._S2 = np.zeros(F), np.zeros((F, F))
            self._V = np.zeros((F, 0))

    @property
    def n(self) -> int:
        return self._n

    @property
    def full(self) -> bool:
        return self._n == self.window

    @property
    def n_valid(self) -> int:
        """Components that exist for the current window (at most n - 1 after centring)."""
        limit = self._n - 1 if self.route != "explicit" else min(self._n - 1, self._Phi.shape[1])
        w = self._w[: max(0, min(self.n_track, limit))]
        # components with (numerically) zero variance have no direction: leave them out
        return int((w > 1e-10 * max(w[0], 0.0)).sum()) if len(w) else 0

    @property
    def eigenvalues(self) -> np.ndarray:
        return self._w[: self.n_valid].copy()

    def order(self) -> np.ndarray:
        """Ring slots from the oldest state to the newest."""
        if self._n < self.window:
            return np.arange(self._n)
        return (self._head + np.arange(self.window)) % self.window

    @property
    def states(self) -> np.ndarray:
        return self._X[self.order()].copy()

    def window_spread(self) -> float:
        """RMS distance of the window's states from their mean (raw units)."""
        return self._window_stats()[1]

    def normalised(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, float) - self.center) / self.scale

    # ----------------------------------------------------------------- push
    def push(self, x: np.ndarray) -> None:
        """Add a state, dropping the oldest when the window is full. ValueError on bad x."""
        x = as_state(x, "x", self.dim)
        s = self._head
        old = self._X[s].copy() if self.full else None
        if old is not None:
            self._sum -= old
            self._sumsq -= old @ old
        self._X[s] = x
        self._sum += x
        self._sumsq += x @ x
        self._n = min(self._n + 1, self.window)
        self._head = (s + 1) % self.window
        self.stats["pushes"] += 1
        self._since_resolve += 1
        small = max(_EXACT_BELOW, 2 * (self.n_track + self.oversample))
        if self._n <= small or self._since_resolve >= self.resolve_every:
            if self._needs_renorm():
                self._renormalise()
            self._resolve()
        elif self._needs_renorm():
            self._renormalise()
            if self.route == "gram":
                self._rewarm()
            else:
                self._resolve()
        elif self.route == "explicit":
            self._push_explicit(s, old)
        elif self.route == "gram":
            self._push_gram(s, old is not None)
        else:
            self._K_row(s)
            self._resolve(kernel=False)

    def extend(self, states: np.ndarray) -> None:
        """Push many states at once with a single exact solve at the end (a warm start
        from a recorded trajectory). The window is the same as after pushing them one by
        one; the normalisation is refreshed from it."""
        S = np.asarray(states, dtype=float)
        if S.ndim != 2 or S.shape[1] != self.dim:
            raise ValueError(f"states: expected shape (n, {self.dim}), got {S.shape}")
        if not np.all(np.isfinite(S)):
            raise ValueError("states: expected finite numbers")
        if len(S) == 0:
            return
        for x in S[-self.window:] if len(S) > self.window else S:
            s = self._head
            self._X[s] = x
            self._n = min(self._n + 1, self.window)
            self._head = (s + 1) % self.window
        self.stats["pushes"] += len(S)
        if self.normalize:
            self._renormalise()
        self._resolve()
        self._dQ = np.zeros((0, 0))

    def _window_stats(self) -> tuple[np.ndarray, float]:
        n = max(self._n, 1)
        mean = self._sum / n
        var = max(self._sumsq / n - mean @ mean, 0.0)
        return mean, float(np.sqrt(var))

    def _scale_floor(self, mean: np.ndarray) -> float:
        return 1e-9 * (1.0 + float(np.abs(mean).max(initial=0.0)))

    def _needs_renorm(self) -> bool:
        if not self.normalize:
            return False
        mean, sc = self._window_stats()
        sc = max(sc, self._scale_floor(mean))
        if self._n <= 1:
            return True
        tol = self.renorm_tol
        # the RBF kernel only sees differences: a moving centre changes nothing
        moved = self.kernel.name != "rbf" and np.linalg.norm(mean - self.center) > tol * self.scale
        return moved or not (1.0 / (1.0 + tol) <= sc / self.scale <= 1.0 + tol)

    def _renormalise(self) -> None:
        idx = self.order()
        X = self._X[idx]
        self.center = X.mean(0)
        self.scale = max(float(np.sqrt(((X - self.center) ** 2).sum(1).mean())), self._scale_floor(self.center))
        self.stats["renormalisations"] += 1

    # ----------------------------------------------------------------- exact
    def _resolve(self, kernel: bool = True) -> None:
        """Exact re-solve of the current window (also resets running sums).

        kernel=False reuses the stored kernel matrix (the exact route keeps it by rows).
        """
        n, idx = self._n, self.order()
        self._since_resolve = 0
        self.stats["resolves"] += 1
        X = self._X[idx]
        self._sum, self._sumsq = X.sum(0), float((X * X).sum())
        Z = self.normalised(self._X[:n] if n < self.window else self._X)
        if self.route == "explicit":
            self._Phi[: len(Z)] = self.kernel.features(Z)
            P = self._Phi[idx]
            self._s1 = P.sum(0)
            self._S2 = P.T @ P
            self._eig_explicit()
            return
        m = len(Z)
        if kernel:
            self._K[:m, :m] = self.kernel(Z, Z)
        self._r = self._K[:m, :m].mean(0)
        G = self._centred_gram()
        b = min(self.n_track + self.oversample, n)
        w, Q = eigh(G, subset_by_index=[n - b, n - 1], driver="evr")
        self._w, self._Q = w[::-1].copy(), Q[:, ::-1].copy()
        self._GQ = self._Q * self._w
        self.stats["residual"] = 0.0

    def _centred_gram(self) -> np.ndarray:
        m = self._n
        K = self._K[:m, :m]
        r = self._r
        return K - r[:, None] - r[None, :] + r.mean()

    def _rewarm(self) -> None:
        """After a normalisation change every kernel entry moves a little: recompute K and
        refine the previous eigenvectors (warm start) instead of a full re-solve."""
        m = self._n
        Z = self.normalised(self._X[:m])
        self._K[:m, :m] = self.kernel(Z, Z)
        self._r = self._K[:m, :m].mean(0)
        b = min(self.n_track + self.oversample, m)
        Q, extra = self._Q, np.zeros((m, 0))
        if Q.shape[0] < m:  # the window also grew by this push
            Q = np.vstack([Q, np.zeros((m - Q.shape[0], Q.shape[1]))])
            extra = np.eye(m)[:, Q.shape[0] - 1:]
        self._rayleigh_ritz(Q, self._gmul(Q), extra, b)

    # ----------------------------------------------------------------- explicit route
    def _push_explicit(self, s: int, old: np.ndarray | None) -> None:
        if old is not None:  # the slot held the dropped state: remove its features
            p_old = self._Phi[s]
            self._s1 -= p_old
            self._S2 -= np.outer(p_old, p_old)
        p = self.kernel.features(self.normalised(self._X[s][None]))[0]
        self._Phi[s] = p
        self._s1 += p
        self._S2 += np.outer(p, p)
        self._eig_explicit()

    def _eig_explicit(self) -> None:
        n = self._n
        C = self._S2 - np.outer(self._s1, self._s1) / n
        C = 0.5 * (C + C.T)
        F = C.shape[0]
        b = min(self.n_track + self.oversample, F)
        w, V = np.linalg.eigh(C)  # F x F is small: the full solve beats scipy's call overhead
        self._w, self._V = np.maximum(w[::-1][:b], 0.0), V[:, ::-1][:, :b].copy()

    # ----------------------------------------------------------------- gram route
    def _K_row(self, s: int) -> np.ndarray:
        """Recompute kernel row/column of slot s; return the change of that row."""
        m = self._n if self._n < self.window else self.window
        z = self.normalised(self._X[s][None])
        Zall = self.normalised(self._X[:m])
        row = self.kernel(z, Zall)[0]
        grew = self._n > len(self._r)
        delta = row - self._K[s, :m] if not grew else row
        self._K[s, :m] = row
        self._K[:m, s] = row
        if grew:  # the window grew by one: mean over one more column
            r = np.empty(m)
            r[:-1] = (self._r * (m - 1) + row[:-1]) / m
            r[-1] = row.mean()
            self._r = r
        else:
            r = self._r + delta / m
            r[s] = row.mean()
            self._r = r
        return delta

    def _gmul(self, V: np.ndarray) -> np.ndarray:
        """G @ V without forming G (G = H K H)."""
        m = self._n
        Vc = V - V.mean(0)
        Y = self._K[:m, :m] @ Vc
        return Y - Y.mean(0)

    def _push_gram(self, s: int, replaced: bool) -> None:
        m = self._n
        if replaced:
            delta = self._K_row(s)
            w = delta.copy()
            w[s] -= 0.5 * delta[s]
            h = -np.full(m, 1.0 / m)
            h[s] += 1.0
            w -= w.mean()
            Q = self._Q
            # G_new Q = G_old Q + h (w^T Q) + w (h^T Q): O(M b), no matvec with G
            GQ = self._GQ + np.outer(h, w @ Q) + np.outer(w, h @ Q)
            # the last push's change of the top vectors predicts this one's (the window
            # slides smoothly), so it joins the first search space at no extra pass over K
            extra = np.column_stack([h, w, self._dQ]) if self._dQ.shape[0] == m else np.column_stack([h, w])
        else:
            self._K_row(s)
            Q = np.vstack([self._Q, np.zeros((1, self._Q.shape[1]))])
            GQ = self._gmul(Q)
            e = np.zeros(m)
            e[s] = 1.0
            extra = e[:, None]
        b = min(self.n_track + self.oversample, m)
        Q_old = self._Q
        self._rayleigh_ritz(Q, GQ, extra, b)
        D = min(self.n_track, b)
        if replaced and self._Q.shape == Q_old.shape:
            sign = np.sign(np.einsum("ij,ij->j", Q_old[:, :D], self._Q[:, :D]))
            self._dQ = self._Q[:, :D] - Q_old[:, :D] * np.where(sign == 0, 1.0, sign)
        else:
            self._dQ = np.zeros((0, 0))

    def _rayleigh_ritz(self, Q, GQ, extra, b) -> None:
        """Rayleigh-Ritz on a growing search space V = [Q, extra, residuals, ...].

        The space keeps every direction added during this push (a block Krylov space, so
        convergence is much faster than restarted iteration); each iteration costs one
        pass over K for the new directions. It is truncated to the top b Ritz vectors at
        the end, or when it reaches `max_space` columns.
        """
        D = min(self.n_track, b)
        V, GV = Q, GQ
        max_space = max(4 * b, b + 12)
        for it in range(self.max_iter + 1):
            Z = _orth_against(V, extra)
            if Z.shape[1]:
                V, GV = np.hstack([V, Z]), np.hstack([GV, self._gmul(Z)])
            T = V.T @ GV
            w, Y = np.linalg.eigh(0.5 * (T + T.T))
            top = np.argsort(w)[::-1][:b]
            w, Y = w[top], Y[:, top]
            Q, GQ = V @ Y, GV @ Y
            R = GQ[:, :D] - Q[:, :D] * w[:D]
            rn = np.linalg.norm(R, axis=0)
            scale = max(abs(w[0]), np.finfo(float).tiny)
            res = float(rn.max() / scale)
            self.stats["iterations"] += 1
            if res <= self.tol:
                self._w, self._Q, self._GQ = w, Q, GQ
                self.stats["residual"] = res
                return
            if V.shape[1] + D > max_space:  # restart from the current Ritz vectors
                V, GV = Q, GQ
            # expand with the residuals of the unconverged top-D vectors; the guard
            # vectors ride along and sharpen over successive pushes
            extra = R[:, rn / scale > self.tol]
        # drift guard: the iteration did not converge, solve exactly
        self.stats["guard_resolves"] += 1
        self._resolve()

    # ----------------------------------------------------------------- queries
    def scores(self, X: np.ndarray, k: int | None = None) -> np.ndarray:
        """Scores of query states X (m, d) on the top k components (eq. 6-7): (m, k)."""
        k = self.n_valid if k is None else min(int(k), self.n_valid)
        Z = self.normalised(np.atleast_2d(X))
        if k == 0:
            return np.zeros((len(Z), 0))
        if self.route == "explicit":
            mu = self._s1 / self._n
            return (self.kernel.features(Z) - mu) @ self._V[:, :k]
        return self._centred_rows(Z) @ self._alpha(k)

    def window_scores(self, k: int | None = None) -> np.ndarray:
        """Scores of the window's own states, oldest first: (n, k)."""
        k = self.n_valid if k is None else min(int(k), self.n_valid)
        idx = self.order()
        if k == 0:
            return np.zeros((len(idx), 0))
        if self.route == "explicit":
            P = self._Phi[idx]
            return (P - self._s1 / self._n) @ self._V[:, :k]
        # G alpha_l = sqrt(lambda_l) u_l: no kernel rows needed
        return (self._Q[:, :k] * np.sqrt(np.maximum(self._w[:k], 0.0)))[idx]

    def projection_coefficients(self, X: np.ndarray, k: int | None = None) -> np.ndarray:
        """P phi(x) (eq. 8) as coefficients on the centred window features, oldest first.

        Sign-independent, so it compares across routes and solvers. Gram/exact routes only.
        """
        if self.route == "explicit":
            raise ValueError("projection_coefficients: use projection_features on the explicit route")
        k = self.n_valid if k is None else min(int(k), self.n_valid)
        A = self._alpha(k)
        return (self.scores(X, k) @ A.T)[:, self.order()]

    def projection_features(self, X: np.ndarray, k: int | None = None) -> np.ndarray:
        """P (phi(x) - mean) in explicit feature coordinates (polynomial kernel only)."""
        k = self.n_valid if k is None else min(int(k), self.n_valid)
        if self.route == "explicit":
            return self.scores(X, k) @ self._V[:, :k].T
        P = self.kernel.features(self.normalised(self._X[self.order()]))
        Pc = P - P.mean(0)
        return self.projection_coefficients(X, k) @ Pc

    def _alpha(self, k: int) -> np.ndarray:
        w = np.maximum(self._w[:k], np.finfo(float).tiny)
        return self._Q[:, :k] / np.sqrt(w)

    def _centred_rows(self, Z: np.ndarray) -> np.ndarray:
        m = self._n
        Zw = self.normalised(self._X[:m])
        Kx = self.kernel(Z, Zw)
        r = self._r
        return Kx - Kx.mean(1, keepdims=True) - r[None, :] + r.mean()


def _orth_against(Q: np.ndarray, X: np.ndarray, drop: float = 1e-8) -> np.ndarray:
    """Orthonormal basis of the part of span(X) orthogonal to the orthonormal Q.

    Directions that are almost inside span(Q) (relative size < drop) are dropped: their
    rounding error would break the orthogonality Rayleigh-Ritz relies on.
    """
    if X.size == 0:
        return X.reshape(Q.shape[0], 0)
    norms = np.linalg.norm(X, axis=0)
    X = X[:, norms > 0] / norms[norms > 0]
    for _ in range(2):  # twice is enough (Kahan-Parlett)
        X = X - Q @ (Q.T @ X)
    U, sv, _ = np.linalg.svd(X, full_matrices=False)
    U = U[:, sv > drop]
    U = U - Q @ (Q.T @ U)
    U, _ = np.linalg.qr(U)
    return U
