"""The whole analysis of one study folder: read, aggregate, test, plot, report."""
from __future__ import annotations

import platform
import time
from collections import Counter
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import pandas as pd

from analysis.aggregate import KNOWN, Aggregation, Measure, aggregate, design_factors
from analysis.rm_anova import AnalysisError
from analysis.stats import MeasureResult, Options, analyse, pick_simple_factor


@dataclass
class Summary:
    study: str
    path: str
    sessions: int
    participants: list[str]
    simulated: str                     # "all", "none" or "some"
    protocol_hashes: list[str]
    options: Options
    aggregation: Aggregation
    results: list[MeasureResult]
    failures: dict[str, str]           # measure -> why it could not be analysed
    problems: list[str]                # from the storage reader
    notes: list[str]
    versions: dict[str, str]
    labels: dict[str, dict[str, str]] = field(default_factory=dict)  # factor -> level -> label
    session_status: dict[str, int] = field(default_factory=dict)    # completed: 11, withdrawn: 1
    figures: dict[str, dict] = field(default_factory=dict)   # measure -> {"png": bytes, "stem": str}
    timings: dict[str, float] = field(default_factory=dict)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("constraint-study", "numpy", "scipy", "pandas", "statsmodels", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def protocol_levels(sessions: list[dict], factors: list[str]) -> dict[str, list[str]]:
    """Level order as the protocol lists it (design.factors), so tables follow the protocol."""
    for s in sessions:
        proto = s.get("protocol") or {}
        table = (proto.get("design") or {}).get("factors") or proto.get("factors") or {}
        if isinstance(table, dict):
            out = {}
            for f in factors:
                lv = table.get(f)
                if isinstance(lv, dict):
                    lv = lv.get("levels")
                if isinstance(lv, list):
                    out[f] = [str(x) for x in lv]
            if out:
                return out
    return {}


def level_labels(sessions: list[dict]) -> dict[str, dict[str, str]]:
    """Display labels of levels from the protocol ([levels.<factor>.<level>] label = ...)."""
    for s in sessions:
        table = (s.get("protocol") or {}).get("levels") or {}
        if isinstance(table, dict) and table:
            return {str(f): {str(lv): str(v["label"]) for lv, v in levels.items()
                             if isinstance(v, dict) and v.get("label")}
                    for f, levels in table.items() if isinstance(levels, dict)}
    return {}


def parse_levels(items: list[str] | None) -> dict[str, list[str]]:
    """['assistance=none,c1,c3'] -> {'assistance': ['none', 'c1', 'c3']}."""
    out = {}
    for item in items or []:
        name, sep, rest = item.partition("=")
        if not sep or not name or not rest:
            raise AnalysisError(f"--levels {item!r}: expected FACTOR=LEVEL,LEVEL,...")
        out[name.strip()] = [x.strip() for x in rest.split(",") if x.strip()]
    return out


def resolve_measures(names: list[str] | None) -> list[Measure] | None:
    if not names:
        return None
    return [KNOWN.get(n, Measure(n, n)) for n in names]


def load(path: str | Path):
    """The study through the storage reader (the only way analysis reads data)."""
    from study.storage import read_study
    p = Path(path)
    if not p.is_dir():
        raise AnalysisError(f"{p}: no such study folder (expected data/<study>/ with "
                            f"<participant>/<session>/trials.csv inside)")
    return read_study(p)


def analyze(path: str | Path, opt: Options | None = None, measures: list[str] | None = None,
            levels: dict[str, list[str]] | None = None, factors: list[str] | None = None,
            exclude: list[str] | None = None, drop_simulated: bool = False) -> Summary:
    """Statistics for every measure present; raises AnalysisError when nothing can be analysed.

    exclude: participant IDs the analyst leaves out (named in the report);
    drop_simulated: leave out sessions marked simulated.
    """
    opt = opt or Options()
    t0 = time.perf_counter()
    data = load(path)
    t_read = time.perf_counter()
    trials = data.trials
    if trials is None or len(trials) == 0:
        raise AnalysisError(f"{path}: no trials recorded" +
                            (f" (reader problems: {'; '.join(data.problems)})" if data.problems else ""))
    trials, notes = _analyst_exclusions(trials, exclude, drop_simulated)
    declared = list(factors or data.factors)
    used, factor_notes = design_factors(trials, declared)
    notes += factor_notes
    order = protocol_levels(data.sessions, used)
    order.update(levels or {})
    unknown = [m for m in measures or [] if m not in trials.columns]
    if unknown:
        raise AnalysisError(f"--measures: {unknown} not in trials.csv; numeric columns are "
                            f"{[c for c in trials.columns if pd.api.types.is_numeric_dtype(trials[c])]}")
    agg = aggregate(trials, used, resolve_measures(measures), order)
    pick_simple_factor(agg.design, opt.simple_factor)   # a wrong --simple-effects fails once, here
    results, failures = [], {}
    for md in agg.measures:
        try:
            results.append(analyse(md, opt))
        except AnalysisError as exc:
            failures[md.measure.column] = str(exc)
    if not results:
        reasons = [f"{m}: {why}" for m, why in (failures or agg.skipped).items()]
        raise AnalysisError(f"{path}: no measure could be analysed - " + "; ".join(reasons))
    sim = trials["simulated"].astype(str).str.lower().isin(["true", "1"]) \
        if "simulated" in trials else pd.Series([False])
    summary = Summary(
        study=Path(path).resolve().name, path=str(path), sessions=len(data.sessions),
        participants=sorted(trials["participant"].astype(str).unique()),
        simulated="all" if sim.all() else "none" if not sim.any() else "some",
        protocol_hashes=sorted({str(s.get("protocol_sha256", "")) for s in data.sessions}),
        options=opt, aggregation=agg, results=results, failures=failures,
        problems=list(data.problems), notes=notes, versions=versions(),
        labels=level_labels(data.sessions),
        session_status=dict(Counter(str(s.get("status", "unknown")) for s in data.sessions)))
    summary.timings["read_s"] = t_read - t0
    summary.timings["statistics_s"] = time.perf_counter() - t_read
    return summary


def _analyst_exclusions(trials: pd.DataFrame, exclude, drop_simulated):
    notes = []
    ids = trials["participant"].astype(str)
    if exclude:
        unknown = sorted(set(exclude) - set(ids))
        if unknown:
            raise AnalysisError(f"--exclude: {unknown} not in this study (participants: "
                                f"{sorted(set(ids))})")
        trials = trials[~ids.isin(exclude)]
        notes.append(f"excluded by the analyst: {', '.join(sorted(exclude))}")
    if drop_simulated and "simulated" in trials:
        sim = trials["simulated"].astype(str).str.lower().isin(["true", "1"])
        if sim.any():
            notes.append(f"simulated sessions left out: "
                         f"{', '.join(sorted(trials.loc[sim, 'participant'].astype(str).unique()))}")
        trials = trials[~sim]
    if trials.empty:
        raise AnalysisError("no trials left after the exclusions asked for")
    return trials, notes


def tables(summary: Summary) -> dict[str, pd.DataFrame]:
    """anova, posthoc, descriptives and exclusions as tidy tables (the CSV files)."""
    anova = pd.concat([r.anova for r in summary.results], ignore_index=True)
    posthoc = pd.concat([r.posthoc for r in summary.results if not r.posthoc.empty],
                        ignore_index=True) if any(not r.posthoc.empty for r in summary.results) \
        else pd.DataFrame()
    desc = pd.concat([r.descriptives for r in summary.results], ignore_index=True)
    excl = [dict(measure=md.measure.column, participant=p, missing_cells="; ".join(cells))
            for md in summary.aggregation.measures for p, cells in md.excluded.items()]
    return {"anova": anova, "posthoc": posthoc, "descriptives": desc,
            "exclusions": pd.DataFrame(excl, columns=["measure", "participant", "missing_cells"])}


def write_outputs(summary: Summary, out: str | Path, figures: bool = True) -> list[Path]:
    """CSV tables, figures (PNG + SVG) and report.md / report.html into `out`."""
    from analysis import report
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    written = []
    for name, table in tables(summary).items():
        p = out / f"{name}.csv"
        table.to_csv(p, index=False)
        written.append(p)
    t1 = time.perf_counter()
    if figures:
        from analysis.figures import bar_figure, save
        method = f"tukey_{summary.options.posthoc_error}"
        for res in summary.results:
            stem = f"fig_{res.data.measure.column}"
            fig = bar_figure(res, method, summary.options.alpha, summary.labels,
                             summary.options.error_bars)
            summary.figures[res.data.measure.column] = {**save(fig, out / "figures", stem),
                                                        "stem": stem}
            written += [out / "figures" / f"{stem}.png", out / "figures" / f"{stem}.svg"]
    t2 = time.perf_counter()
    written += report.write(summary, out)
    t3 = time.perf_counter()
    summary.timings.update(tables_s=t1 - t0, figures_s=t2 - t1, report_s=t3 - t2)
    return written
