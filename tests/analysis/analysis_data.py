"""Data makers shared by the analysis tests (imported by name, like tests/assist/assist_traces.py)."""
from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from analysis.rm_anova import Design


def long_data(levels: dict[str, list[str]], n: int, seed: int, effect: float = 0.6,
              spherical: bool = False) -> pd.DataFrame:
    """participant x cell values with real effects and (by default) non-spherical errors.

    Errors get unequal variances and correlations across cells, so the epsilons differ
    from 1 and Mauchly's test has something to find.
    """
    rng = np.random.default_rng(seed)
    cells = list(itertools.product(*levels.values()))
    k = len(cells)
    if spherical:
        cov = np.eye(k)
    else:
        a = rng.normal(size=(k, k))
        cov = a @ a.T / k + np.diag(np.linspace(0.2, 3.0, k))
    means = rng.normal(0, effect, size=k)
    y = rng.multivariate_normal(means, cov, size=n) + rng.normal(0, 1.0, size=(n, 1))
    rows = []
    for i in range(n):
        for j, cell in enumerate(cells):
            rows.append({"participant": f"P{i:02d}", **dict(zip(levels, cell)), "value": y[i, j]})
    return pd.DataFrame(rows)


def design_of(levels: dict[str, list[str]]) -> Design:
    return Design(tuple(levels), tuple(tuple(v) for v in levels.values()))
