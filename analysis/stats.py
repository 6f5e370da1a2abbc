"""All statistics of one measure: ANOVA, simple effects, post-hoc families."""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from analysis import posthoc
from analysis.aggregate import MeasureData, descriptives
from analysis.rm_anova import AnalysisError, Design, rm_anova, wide_table


@dataclass
class Options:
    correction: str = "auto"         # see rm_anova.CORRECTIONS
    posthoc_error: str = "pooled"    # see posthoc.ERRORS
    alpha: float = 0.05
    simple_factor: str | None = None  # factor compared within each level of the others
    min_participants: int = 2
    error_bars: str = "se"            # "se" (between participants) or "within" (Cousineau-Morey)


@dataclass
class MeasureResult:
    data: MeasureData
    anova: pd.DataFrame      # main effects and interactions, then simple effects (kind column)
    posthoc: pd.DataFrame
    descriptives: pd.DataFrame
    simple_factor: str | None
    normality: dict | None = None  # Shapiro-Wilk of the ANOVA residuals: {"W", "p", "n"}
    notes: list[str] = field(default_factory=list)   # e.g. a simple effect that was not testable


def residual_normality(wide: pd.DataFrame) -> dict | None:
    """Shapiro-Wilk on participant x cell residuals (participant and cell means removed).

    A rough check (the residuals are not independent), as reported by most RM-ANOVA
    write-ups; None when there are too few values for the test."""
    y = wide.to_numpy(dtype=float)
    r = (y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()).ravel()
    if r.size < 3 or np.ptp(r) == 0:
        return None
    res = stats.shapiro(r)
    return {"W": float(res.statistic), "p": float(res.pvalue), "n": int(r.size)}


def pick_simple_factor(design: Design, wanted: str | None) -> str | None:
    """The factor compared within the others' levels; default: the first that is not `task`."""
    if len(design.factors) < 2:
        return None
    if wanted is not None:
        if wanted not in design.factors:
            raise AnalysisError(f"--simple-effects {wanted!r} is not a factor of this study "
                                f"(factors: {list(design.factors)})")
        return wanted
    return next((f for f in design.factors if f != "task"), design.factors[0])


def marginal(wide: pd.DataFrame, design: Design, factor: str) -> pd.DataFrame:
    """participant x level means of one factor, averaged over the other factors."""
    if len(design.factors) == 1:
        return wide
    t = wide.T.groupby(level=factor, observed=True).mean().T
    return t[list(design.levels[design.factors.index(factor)])]


def simple_tables(wide: pd.DataFrame, design: Design, factor: str):
    """(label, participant x level table) for `factor` within each combination of the others."""
    i = design.factors.index(factor)
    others = [f for f in design.factors if f != factor]
    other_levels = [design.levels[design.factors.index(f)] for f in others]
    for combo in itertools.product(*other_levels):
        cols = []
        for lv in design.levels[i]:
            cell = list(combo)
            cell.insert(i, lv)
            cols.append(tuple(cell))
        table = wide[cols]
        table.columns = list(design.levels[i])
        label = ", ".join(f"{f}={v}" for f, v in zip(others, combo))
        yield label, table


def analyse(md: MeasureData, opt: Options) -> MeasureResult:
    """ANOVA, simple effects, Tukey and Holm families and descriptives of one measure."""
    n = len(md.participants)
    if n < max(2, opt.min_participants):
        raise AnalysisError(
            f"{md.measure.column}: {n} participant(s) with data in every cell "
            f"{md.participants}; the repeated-measures ANOVA needs at least "
            f"{max(2, opt.min_participants)}" + (f" (excluded for missing cells: "
                                                 f"{sorted(md.excluded)})" if md.excluded else ""))
    design = md.design
    wide = wide_table(md.cell_means, design)
    anova = rm_anova(wide, design, opt.correction, opt.alpha)
    anova.insert(0, "kind", ["main" if " x " not in e else "interaction" for e in anova["effect"]])
    families = []
    for f, lv in zip(design.factors, design.levels):
        if len(lv) > 2:
            families.append((f, "main", marginal(wide, design, f)))
    simple = pick_simple_factor(design, opt.simple_factor)
    simple_rows = []
    notes = []
    if simple is not None:
        for label, table in simple_tables(wide, design, simple):
            one = Design((simple,), (tuple(table.columns),))
            try:
                row = rm_anova(table, one, opt.correction, opt.alpha, statsmodels=False)
            except AnalysisError as exc:  # one flat level must not sink the whole measure
                notes.append(f"{simple} within {label}: not tested ({exc})")
                continue
            row["effect"] = f"{simple} within {label}"
            row.insert(0, "kind", "simple")
            simple_rows.append(row)
            families.append((f"{simple} within {label}", "simple", table))
    if simple_rows:
        anova = pd.concat([anova, *simple_rows], ignore_index=True)
    ph = []
    for name, kind, table in families:
        for part in (posthoc.tukey(table, opt.posthoc_error, opt.alpha),
                     posthoc.paired_holm(table, opt.alpha)):
            part.insert(0, "family", name)
            part.insert(1, "kind", kind)
            ph.append(part)
    ph_table = pd.concat(ph, ignore_index=True) if ph else pd.DataFrame()
    if not ph_table.empty:
        ph_table.insert(0, "measure", md.measure.column)
        ph_table["significant"] = ph_table["p"] < opt.alpha
    anova.insert(0, "measure", md.measure.column)
    return MeasureResult(md, anova, ph_table, descriptives(md), simple, residual_normality(wide),
                         notes)
