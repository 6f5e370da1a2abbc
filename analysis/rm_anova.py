"""Repeated-measures ANOVA of an all-within design, with sphericity checks.

Input is one value per participant and cell (the cell means). The F tests come
from statsmodels' `AnovaRM`; the same effects are rebuilt here from orthonormal
contrasts (for every effect, main or interaction: the Kronecker product of each
factor's contrasts, averaging over the factors not in the effect), which gives
the sums of squares for the effect sizes, Mauchly's test and the
Greenhouse-Geisser / Huynh-Feldt epsilons in one pass. The two routes must agree
on F; a disagreement is a bug and raises.
"""
from __future__ import annotations

import contextlib
import itertools
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats
from statsmodels.stats.anova import AnovaRM

CORRECTIONS = ("auto", "gg", "hf", "none")

try:  # present wherever scikit-learn is; without it the results are the same, only slower
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None


def _one_blas_thread():
    """AnovaRM's OLS pseudo-inverse is small; OpenBLAS threads only contend on a busy machine
    (measured 1.36 s vs 0.044 s for one 360 x 300 SVD on 2 loaded cores)."""
    return threadpool_limits(1, "blas") if threadpool_limits else contextlib.nullcontext()


class AnalysisError(ValueError):
    """Data that cannot be analysed as asked; the message says why and what was expected."""


@dataclass(frozen=True)
class Design:
    """Within-subject factors and their levels, in display order."""

    factors: tuple[str, ...]
    levels: tuple[tuple[str, ...], ...]

    @property
    def cells(self) -> list[tuple[str, ...]]:
        return list(itertools.product(*self.levels))

    def effects(self) -> list[tuple[str, ...]]:
        """Main effects, then two-way interactions, ... (statsmodels' order)."""
        out = []
        for r in range(1, len(self.factors) + 1):
            out.extend(itertools.combinations(self.factors, r))
        return out


def effect_name(effect: tuple[str, ...]) -> str:
    return " x ".join(effect)


def wide_table(cell_means: pd.DataFrame, design: Design, value: str = "value",
               subject: str = "participant") -> pd.DataFrame:
    """participant x cell matrix, columns in `design.cells` order; raises if a cell is missing."""
    wide = cell_means.pivot_table(index=subject, columns=list(design.factors), values=value,
                                  aggfunc="mean", observed=True)
    cols = pd.MultiIndex.from_tuples(design.cells, names=list(design.factors)) \
        if len(design.factors) > 1 else pd.Index([c[0] for c in design.cells], name=design.factors[0])
    wide = wide.reindex(columns=cols)
    if wide.isna().any().any():
        bad = wide.index[wide.isna().any(axis=1)].tolist()
        raise AnalysisError(f"participants {bad} lack some cells; exclude them before the ANOVA")
    return wide


def orthonormal_contrasts(k: int) -> np.ndarray:
    """(k, k-1) contrasts orthogonal to the mean and to each other, unit length."""
    q, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, :-1]]))
    c = q[:, 1:]
    # QR's signs are arbitrary; fix them so results are reproducible bit for bit.
    return c * np.where(c[0] < 0, -1.0, 1.0)


def effect_contrasts(design: Design, effect: tuple[str, ...]) -> np.ndarray:
    """(n_cells, df) matrix: contrasts for factors in the effect, unit mean for the rest."""
    mat = np.ones((1, 1))
    for f, lv in zip(design.factors, design.levels):
        k = len(lv)
        part = orthonormal_contrasts(k) if f in effect else np.full((k, 1), 1 / np.sqrt(k))
        mat = np.kron(mat, part)
    return mat


def mauchly(cov: np.ndarray, n: int, n_conditions: int) -> tuple[float, float, float, float]:
    """Mauchly's W, chi-square, df and p from the contrast covariance (R's mauchly.test).

    Like R (and pingouin), the second-order term of the chi-square approximation uses
    the number of conditions of the whole design, also for main effects.
    """
    d = cov.shape[0]
    df_resid = n - 1
    dof = d * (d + 1) / 2 - 1
    if d < 2:
        return np.nan, np.nan, 0.0, np.nan
    if df_resid < d:  # covariance is singular: not testable
        return np.nan, np.nan, dof, np.nan
    sign, logdet = np.linalg.slogdet(cov)
    tr = np.trace(cov)
    if sign <= 0 or tr <= 0:
        return 0.0, np.inf, dof, 0.0
    log_w = logdet - d * np.log(tr / d)
    f = 1 - (2 * d**2 + d + 2) / (6 * d * df_resid)
    w2 = ((d + 2) * (d - 1) * (d - 2) * (2 * d**3 + 6 * d**2 + 3 * n_conditions + 2)
          / (288 * (df_resid * d * f) ** 2))
    chi_sq = -df_resid * f * log_w
    p1 = stats.chi2.sf(chi_sq, dof)
    p2 = stats.chi2.sf(chi_sq, dof + 4)
    return float(np.exp(log_w)), float(chi_sq), float(dof), float(p1 + w2 * (p2 - p1))


def epsilons(cov: np.ndarray, n: int) -> tuple[float, float, float]:
    """Greenhouse-Geisser, Huynh-Feldt (1976, as SPSS and pingouin) and lower-bound epsilon."""
    d = cov.shape[0]
    if d < 2:
        return 1.0, 1.0, 1.0
    tr = np.trace(cov)
    tr2 = np.trace(cov @ cov)
    gg = min(tr**2 / (d * tr2), 1.0) if tr2 > 0 else 1.0
    den = d * (n - 1 - d * gg)
    hf = min((n * d * gg - 2) / den, 1.0) if den > 0 else 1.0
    return float(gg), float(hf), 1.0 / d


def _statsmodels_f(wide: pd.DataFrame, design: Design) -> dict[tuple[str, ...], tuple]:
    """F, df1, df2, p for every effect from statsmodels' AnovaRM."""
    codes = [f"f{i}" for i in range(len(design.factors))]  # AnovaRM builds formulas: plain names only
    long = wide.copy()
    long.columns = [f"c{j}" for j in range(long.shape[1])]
    long = long.reset_index(names="subj").melt(id_vars="subj", var_name="cell", value_name="y")
    cell_idx = long["cell"].str[1:].astype(int).to_numpy()
    for i, code in enumerate(codes):
        long[code] = [design.cells[j][i] for j in cell_idx]
    with _one_blas_thread():
        table = AnovaRM(long, "y", "subj", within=codes).fit().anova_table
    out = {}
    for effect in design.effects():
        key = ":".join(codes[design.factors.index(f)] for f in effect)
        row = table.loc[key]
        out[effect] = (float(row["F Value"]), float(row["Num DF"]), float(row["Den DF"]),
                       float(row["Pr > F"]))
    return out


def rm_anova(wide: pd.DataFrame, design: Design, correction: str = "auto",
             alpha: float = 0.05, statsmodels: bool = True) -> pd.DataFrame:
    """One row per effect: F test, effect sizes, sphericity, corrected df and p.

    correction: "auto" applies Greenhouse-Geisser when Mauchly's test is significant
    (or not testable), "gg"/"hf" always correct effects with more than one df,
    "none" never does. The chosen line is in df1_rep, df2_rep, p_rep, correction.
    statsmodels=False takes F from the contrasts alone (used for the many one-way simple
    effects, where AnovaRM's dummy-coded OLS dominates the run time).
    """
    if correction not in CORRECTIONS:
        raise AnalysisError(f"correction must be one of {CORRECTIONS}, got {correction!r}")
    y = wide.to_numpy(dtype=float)
    n, n_cells = y.shape
    if n < 2:
        raise AnalysisError(f"a repeated-measures ANOVA needs at least 2 participants with "
                            f"complete data, got {n}")
    if not np.isfinite(y).all():
        raise AnalysisError("cell means contain NaN or infinite values")
    within = y - y.mean(axis=1, keepdims=True)
    if np.sum(within**2) <= 1e-24 * max(1.0, float(np.sum(y**2))):
        raise AnalysisError("the values do not vary within participants (every cell equal), so "
                            "no F test is defined")
    sm = _statsmodels_f(wide, design) if statsmodels else None

    subj = y.mean(axis=1)
    ss_subjects = n_cells * float(np.sum((subj - subj.mean()) ** 2))
    rows = []
    for effect in design.effects():
        z = y @ effect_contrasts(design, effect)
        d = z.shape[1]
        zc = z - z.mean(axis=0)
        ss = n * float(z.mean(axis=0) @ z.mean(axis=0))
        ss_err = float(np.sum(zc**2))
        cov = zc.T @ zc / (n - 1)
        df1, df2 = d, d * (n - 1)
        mine = (ss / df1) / (ss_err / df2) if ss_err > 0 else np.inf
        if sm is None:
            f_val, sm_df1, sm_df2 = mine, df1, df2
            p = float(stats.f.sf(mine, df1, df2)) if np.isfinite(mine) else 0.0
        else:
            f_val, sm_df1, sm_df2, p = sm[effect]
        if not np.isfinite(f_val):
            raise AnalysisError(f"{effect_name(effect)}: zero error variance (every participant "
                                f"shows the same pattern), so the F test is undefined")
        if not np.isclose(mine, f_val, rtol=1e-6, atol=1e-9) or (sm_df1, sm_df2) != (df1, df2):
            raise RuntimeError(f"internal check failed for {effect_name(effect)}: contrast F "
                               f"{mine} vs AnovaRM {f_val}")
        w, chi2, sph_df, sph_p = mauchly(cov, n, n_cells)
        gg, hf, lb = epsilons(cov, n)
        rows.append(dict(
            effect=effect_name(effect), df1=df1, df2=df2, ss=ss, ss_error=ss_err,
            ms=ss / df1, ms_error=ss_err / df2, F=f_val, p=p,
            eta2_partial=ss / (ss + ss_err) if ss + ss_err > 0 else np.nan,
            mauchly_W=w, mauchly_chi2=chi2, mauchly_df=sph_df, mauchly_p=sph_p,
            eps_gg=gg, eps_hf=hf, eps_lb=lb,
            df1_gg=df1 * gg, df2_gg=df2 * gg, p_gg=float(stats.f.sf(f_val, df1 * gg, df2 * gg)),
            df1_hf=df1 * hf, df2_hf=df2 * hf, p_hf=float(stats.f.sf(f_val, df1 * hf, df2 * hf)),
        ))
    table = pd.DataFrame(rows)
    # Generalised eta^2 (Olejnik & Algina 2003; Bakeman 2005) for all-within designs:
    # the effect against itself plus subjects plus every error term.
    total_err = ss_subjects + table["ss_error"].sum()
    table["eta2_generalized"] = table["ss"] / (table["ss"] + total_err)
    table["n"] = n
    _choose_correction(table, correction, alpha)
    return table


def _choose_correction(table: pd.DataFrame, correction: str, alpha: float) -> None:
    kinds, df1s, df2s, ps = [], [], [], []
    for r in table.itertuples():
        kind = "none"
        if r.df1 > 1:
            violated = not (r.mauchly_p >= alpha)  # NaN (not testable) counts as violated
            if correction == "gg" or (correction == "auto" and violated):
                kind = "gg"
            elif correction == "hf":
                kind = "hf"
        eps = {"none": 1.0, "gg": r.eps_gg, "hf": r.eps_hf}[kind]
        kinds.append(kind)
        df1s.append(r.df1 * eps)
        df2s.append(r.df2 * eps)
        ps.append({"none": r.p, "gg": r.p_gg, "hf": r.p_hf}[kind])
    table["correction"] = kinds
    table["df1_rep"] = df1s
    table["df2_rep"] = df2s
    table["p_rep"] = ps
