"""From the trials table to one value per participant, cell and measure.

Practice trials and aborted trials are excluded (and counted); timeouts stay in,
since their time and deviation are real observations (counted too). Each cell's
value is the mean over its repetitions of the non-empty entries, so
questionnaires asked once per condition aggregate the same way as per-trial
measures. Participants missing a cell of a measure are listed and excluded from
that measure only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis.rm_anova import AnalysisError, Design


@dataclass(frozen=True)
class Measure:
    column: str
    label: str
    unit: str = ""
    plot_unit: str = ""      # figures may show another unit (deviation in mm) ...
    plot_scale: float = 1.0  # ... = stored value x plot_scale

    @property
    def axis_label(self) -> str:
        return f"{self.label} ({self.unit})" if self.unit else self.label

    @property
    def plot_label(self) -> str:
        unit = self.plot_unit or self.unit
        return f"{self.label} ({unit})" if unit else self.label


# The dependent measures, in report order; absent (all-empty) ones are skipped.
MEASURES = (
    Measure("duration_s", "Task execution time", "s"),
    Measure("mean_deviation_m", "Mean deviation", "m", "mm", 1000.0),
    Measure("rating_intelligence", "Rating of the robot's intelligence", "Likert"),
    Measure("tlx_raw", "NASA-TLX (raw)", "0-100"),
    Measure("tlx_mental", "TLX mental demand", "0-100"),
    Measure("tlx_physical", "TLX physical demand", "0-100"),
    Measure("tlx_temporal", "TLX temporal demand", "0-100"),
    Measure("tlx_performance", "TLX performance", "0-100"),
    Measure("tlx_effort", "TLX effort", "0-100"),
    Measure("tlx_frustration", "TLX frustration", "0-100"),
)
KNOWN = {m.column: m for m in MEASURES}
INCLUDED_STATUS = ("completed", "timeout")


@dataclass
class MeasureData:
    """One measure, ready for the ANOVA: complete participants only."""

    measure: Measure
    design: Design
    cell_means: pd.DataFrame          # participant, factors..., value, n_trials (complete only)
    excluded: dict[str, list[str]]    # participant -> missing cells, e.g. ["assistance=c1, task=arc"]

    @property
    def participants(self) -> list[str]:
        return sorted(self.cell_means["participant"].unique())


@dataclass
class Aggregation:
    design: Design
    trials: pd.DataFrame              # the included trials
    counts: dict[str, int]            # excluded_practice, excluded_aborted, ..., included, timeouts
    trials_per_cell: pd.DataFrame     # participant x cell counts of included trials
    measures: list[MeasureData] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)   # measure -> reason
    without_main: list[str] = field(default_factory=list)   # recorded, but no analysable trial


def default_measures(columns) -> list[Measure]:
    """The known measures, plus any extra Likert item (rating_<id>) of the protocol."""
    out = list(MEASURES)
    extra = [c for c in columns if c.startswith("rating_") and c not in KNOWN]
    at = next(i for i, m in enumerate(out) if m.column == "rating_intelligence") + 1
    out[at:at] = [Measure(c, "Rating: " + c.removeprefix("rating_").replace("_", " "), "Likert")
                  for c in extra]
    return out


def _require_columns(trials: pd.DataFrame, cols: list[str]) -> None:
    missing = [c for c in cols if c not in trials.columns]
    if missing:
        raise AnalysisError(f"trials table has no column(s) {missing}; expected the trials.csv "
                            f"columns of docs/CONTRACTS.md (factor columns named as in the protocol)")


def design_factors(trials: pd.DataFrame, factors: list[str]) -> tuple[list[str], list[str]]:
    """The protocol's factors, plus `task` when it varies within participants; and notes."""
    notes = []
    factors = list(factors)
    if not factors:
        raise AnalysisError("the study declares no within-subject factors (session.json 'factors')")
    main = trials[trials["block"] != "practice"] if "block" in trials else trials
    if "task" not in factors and "task" in main and main["task"].nunique() > 1:
        factors.append("task")
        notes.append("task varies within participants and is not a protocol factor, so it was "
                     "added as a within-subject factor")
    return factors, notes


def level_order(values: pd.Series, preferred: list[str] | None) -> tuple[str, ...]:
    """Levels in the protocol's order when known, else sorted; unknown extras go last."""
    seen = sorted({str(v) for v in values.dropna()})
    if not preferred:
        return tuple(seen)
    pref = [str(p) for p in preferred if str(p) in seen]
    return tuple(pref + [v for v in seen if v not in pref])


def aggregate(trials: pd.DataFrame, factors: list[str], measures: list[Measure] | None = None,
              levels: dict[str, list[str]] | None = None) -> Aggregation:
    """Filter trials, build the design and the per-measure participant x cell means."""
    _require_columns(trials, ["participant", "block", "status", *factors])
    counts = {"trials_total": int(len(trials))}
    practice = trials["block"].astype(str).str.lower() == "practice"
    counts["excluded_practice"] = int(practice.sum())
    status = trials["status"].astype(str).str.lower()
    for s in sorted(set(status[~practice]) - set(INCLUDED_STATUS)):
        counts[f"excluded_{s}"] = int(((status == s) & ~practice).sum())
    kept = trials[~practice & status.isin(INCLUDED_STATUS)].copy()
    counts["included"] = int(len(kept))
    counts["included_timeouts"] = int((status[kept.index] == "timeout").sum())
    if kept.empty:
        raise AnalysisError("no completed or timed-out main trials to analyse "
                            f"({counts['trials_total']} trials in the study)")
    for f in factors:
        if kept[f].isna().any():
            bad = kept.loc[kept[f].isna(), ["participant", "trial_index"]
                           if "trial_index" in kept else ["participant"]]
            raise AnalysisError(f"factor column {f!r} is empty in main trials: "
                                f"{bad.head(5).to_dict('records')}")
        kept[f] = kept[f].astype(str)
    kept["participant"] = kept["participant"].astype(str)
    levels = levels or {}
    design = Design(tuple(factors), tuple(level_order(kept[f], levels.get(f)) for f in factors))
    one_level = [f for f, lv in zip(design.factors, design.levels) if len(lv) < 2]
    if one_level:
        raise AnalysisError(f"factor(s) {one_level} have a single level in the main trials; "
                            f"a within-subject factor needs at least 2")

    per_cell = kept.groupby(["participant", *factors], observed=True).size()
    agg = Aggregation(design, kept, counts, per_cell.rename("n_trials").reset_index())
    agg.without_main = sorted(set(trials["participant"].astype(str)) - set(kept["participant"]))
    chosen = list(measures) if measures is not None else default_measures(kept.columns)
    for m in chosen:
        if m.column not in kept.columns:
            agg.skipped[m.column] = "column not in trials.csv"
            continue
        vals = pd.to_numeric(kept[m.column], errors="coerce")
        if vals.notna().sum() == 0:
            agg.skipped[m.column] = "no values recorded"
            continue
        agg.measures.append(_measure_data(kept.assign(value=vals), m, design))
    return agg


def _measure_data(kept: pd.DataFrame, m: Measure, design: Design) -> MeasureData:
    factors = list(design.factors)
    g = kept.groupby(["participant", *factors], observed=True)["value"]
    means = pd.concat([g.mean(), g.count().rename("n_trials")], axis=1).reset_index()
    means = means[means["n_trials"] > 0]
    full = pd.MultiIndex.from_tuples([(p, *c) for p in sorted(kept["participant"].unique())
                                      for c in design.cells], names=["participant", *factors])
    have = means.set_index(["participant", *factors]).reindex(full)
    missing = have[have["value"].isna()].reset_index()
    excluded: dict[str, list[str]] = {}
    for p, rows in missing.groupby("participant"):
        excluded[str(p)] = [", ".join(f"{f}={r[f]}" for f in factors) for _, r in rows.iterrows()]
    complete = means[~means["participant"].isin(excluded)].reset_index(drop=True)
    return MeasureData(m, design, complete, excluded)


def descriptives(md: MeasureData) -> pd.DataFrame:
    """Mean, SD, SE, n per cell (complete participants), and trials averaged."""
    factors = list(md.design.factors)
    g = md.cell_means.groupby(factors, observed=True)
    out = pd.DataFrame({
        "mean": g["value"].mean(), "sd": g["value"].std(ddof=1), "n": g["value"].count(),
        "trials": g["n_trials"].sum(),
    })
    out["se"] = out["sd"] / np.sqrt(out["n"])
    # Cousineau (2005) within-subject SE with Morey's (2008) correction sqrt(K / (K - 1)):
    # remove each participant's overall level, keep the cell pattern.
    cm = md.cell_means
    k = len(md.design.cells)
    norm = cm["value"] - cm.groupby("participant")["value"].transform("mean") + cm["value"].mean()
    gn = norm.groupby([cm[f] for f in factors], observed=True)
    out["se_within"] = gn.std(ddof=1) / np.sqrt(gn.count()) * np.sqrt(k / (k - 1))
    order = pd.MultiIndex.from_tuples(md.design.cells, names=factors) if len(factors) > 1 \
        else pd.Index([c[0] for c in md.design.cells], name=factors[0])
    out = out.reindex(order).reset_index()
    out.insert(0, "measure", md.measure.column)
    out["unit"] = md.measure.unit
    return out[["measure", *factors, "mean", "sd", "se", "se_within", "n", "trials", "unit"]]
