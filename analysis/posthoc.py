"""Pairwise comparisons after a repeated-measures ANOVA.

Tukey HSD with the studentized range distribution, with one of two error terms:
- "pooled": the error mean square of the matching RM-ANOVA effect (levels x
  participants), df = (k-1)(n-1); the textbook univariate choice, valid under
  sphericity.
- "paired": each pair's own paired-difference variance, df = n-1, as R's emmeans
  does for multivariate (afex) models by default; robust to non-sphericity.
Holm-corrected paired t-tests are given as a robustness line.
Input is a participant x level table (one family of comparisons).
"""
from __future__ import annotations

import functools
import itertools
import warnings

import numpy as np
import pandas as pd
from scipy import stats

ERRORS = ("pooled", "paired")


@functools.lru_cache(maxsize=256)
def q_critical(alpha: float, k: int, df: float) -> float:
    """Upper alpha point of the studentized range; cached, as scipy inverts it numerically (slow)."""
    return float(stats.studentized_range.ppf(1 - alpha, k, df))


def pooled_error(table: pd.DataFrame) -> tuple[float, int]:
    """One-way RM-ANOVA error mean square and df of a participant x level table."""
    y = table.to_numpy(dtype=float)
    n, k = y.shape
    resid = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()
    df = (k - 1) * (n - 1)
    return float(np.sum(resid**2) / df), df


def tukey(table: pd.DataFrame, error: str = "pooled", alpha: float = 0.05) -> pd.DataFrame:
    """All pairs of the table's columns; mean difference is column a minus column b."""
    if error not in ERRORS:
        raise ValueError(f"error must be one of {ERRORS}, got {error!r}")
    y = table.to_numpy(dtype=float)
    n, k = y.shape
    if n < 2 or k < 2:
        raise ValueError(f"Tukey HSD needs at least 2 participants and 2 levels, got {n} x {k}")
    if error == "pooled":
        ms, df_pooled = pooled_error(table)
    rows = []
    for i, j in itertools.combinations(range(k), 2):
        d = y[:, i] - y[:, j]
        diff = float(d.mean())
        if error == "pooled":
            se, df = np.sqrt(2 * ms / n), df_pooled
            term = f"pooled MS_error of the effect, df = (k-1)(n-1) = {df}"
        else:
            se, df = float(d.std(ddof=1) / np.sqrt(n)), n - 1
            term = f"paired-difference SE, df = n-1 = {df}"
        q = abs(diff) / se * np.sqrt(2) if se > 0 else np.inf
        q_crit = q_critical(alpha, k, df)
        half = q_crit / np.sqrt(2) * se
        rows.append(dict(
            level_a=str(table.columns[i]), level_b=str(table.columns[j]),
            mean_a=float(y[:, i].mean()), mean_b=float(y[:, j].mean()), diff=diff, se=se,
            ci_low=diff - half, ci_high=diff + half, statistic="q", value=q, df=df,
            p=float(stats.studentized_range.sf(q, k, df)) if np.isfinite(q) else 0.0,
            method=f"tukey_{error}", error_term=term, n=n, k=k,
            dz=diff / d.std(ddof=1) if d.std(ddof=1) > 0 else np.nan,
        ))
    return pd.DataFrame(rows)


def paired_holm(table: pd.DataFrame, alpha: float = 0.05) -> pd.DataFrame:
    """Paired t-tests of all pairs, Holm-adjusted within the family; unadjusted 95% CIs."""
    y = table.to_numpy(dtype=float)
    n, k = y.shape
    rows = []
    for i, j in itertools.combinations(range(k), 2):
        d = y[:, i] - y[:, j]
        sd = d.std(ddof=1)
        with warnings.catch_warnings():  # near-identical columns: scipy warns, the result stands
            warnings.simplefilter("ignore", RuntimeWarning)
            res = stats.ttest_rel(y[:, i], y[:, j])
        ci = res.confidence_interval(1 - alpha)
        rows.append(dict(
            level_a=str(table.columns[i]), level_b=str(table.columns[j]),
            mean_a=float(y[:, i].mean()), mean_b=float(y[:, j].mean()), diff=float(d.mean()),
            se=float(sd / np.sqrt(n)), ci_low=float(ci.low), ci_high=float(ci.high),
            statistic="t", value=float(res.statistic), df=n - 1, p_unadjusted=float(res.pvalue),
            method="paired_t_holm", error_term=f"paired t, df = n-1 = {n - 1}, Holm-adjusted",
            n=n, k=k, dz=float(d.mean() / sd) if sd > 0 else np.nan,
        ))
    out = pd.DataFrame(rows)
    pvals = out["p_unadjusted"].fillna(1.0).to_numpy()
    out["p"] = holm(pvals)
    return out


def holm(pvals) -> np.ndarray:
    """Holm's step-down adjusted p values (statsmodels' multipletests runs gc.collect per call)."""
    p = np.asarray(pvals, dtype=float)
    m = len(p)
    order = np.argsort(p)
    adj = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adj
    return out
