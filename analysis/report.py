"""report.md and report.html from one Summary.

Both are rendered from the same list of blocks, so they say the same thing. The
HTML embeds the figures as base64 PNG, so the file opens from disk anywhere.
"""
from __future__ import annotations

import base64
import datetime as dt
import html
from pathlib import Path

import pandas as pd

from analysis import apa
from analysis.aggregate import KNOWN
from analysis.apa import number

MAX_PROBLEMS = 20

PAPER_NOTE = (
    "Mehr, Horowitz and Dragan (CDC 2016) print F(2, 56) for their 9-participant 2 x 3 "
    "within-subject design. A repeated-measures ANOVA of 9 participants gives error df "
    "(k - 1)(n - 1) = 2 x 8 = 16 for a three-level effect (F(2, 16)); the df printed in the "
    "paper are not what a correct RM-ANOVA of that design gives. The df in this report come "
    "from the data.")

POLICY = {
    "auto": "Greenhouse-Geisser correction applied where Mauchly's test was significant "
            "(p < alpha) or not computable; uncorrected df otherwise",
    "gg": "Greenhouse-Geisser correction applied to every effect with more than one df",
    "hf": "Huynh-Feldt correction applied to every effect with more than one df",
    "none": "no sphericity correction applied (corrected p values are still in anova.csv)",
}
ERROR_TEXT = {
    "pooled": "the error mean square of the matching RM-ANOVA effect (levels x participants, "
              "univariate pooled error, df = (k - 1)(n - 1)); for simple effects, the error of "
              "the one-way RM-ANOVA within that level",
    "paired": "each pair's paired-difference standard error with df = n - 1 (multivariate "
              "error, as R's emmeans does by default for afex models)",
}


def _effect_words(effect: str) -> str:
    if " within " in effect:
        f, where = effect.split(" within ", 1)
        return f"simple effect of {f} ({where})"
    return f"{effect} interaction" if " x " in effect else f"main effect of {effect}"


def _p(p: float) -> str:
    """p for a table cell: '.011', '< .001'."""
    return apa.p_value(p).removeprefix("p = ").removeprefix("p ")


def _anova_table(anova: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({
        "Effect": anova["effect"],
        "df": [f"{apa.dof(a)}, {apa.dof(b)}" for a, b in zip(anova["df1_rep"], anova["df2_rep"])],
        "F": [f"{x:.2f}" for x in anova["F"]],
        "p": [_p(p) for p in anova["p_rep"]],
        "partial eta^2": [f"{x:.3f}" for x in anova["eta2_partial"]],
        "gen. eta^2": [f"{x:.3f}" for x in anova["eta2_generalized"]],
        "correction": [apa.CORRECTION_NAMES.get(c, "none") for c in anova["correction"]],
    })


def _sphericity_table(anova: pd.DataFrame) -> pd.DataFrame:
    a = anova[anova["df1"] > 1]
    return pd.DataFrame({
        "Effect": a["effect"], "Mauchly W": [number(x) for x in a["mauchly_W"]],
        "chi^2": [number(x) for x in a["mauchly_chi2"]], "df": [apa.dof(x) for x in a["mauchly_df"]],
        "p": [_p(p) for p in a["mauchly_p"]],
        "eps GG": [f"{x:.3f}" for x in a["eps_gg"]], "eps HF": [f"{x:.3f}" for x in a["eps_hf"]],
        "df GG": [f"{apa.dof(x)}, {apa.dof(y)}" for x, y in zip(a["df1_gg"], a["df2_gg"])],
        "p GG": [_p(p) for p in a["p_gg"]],
        "df HF": [f"{apa.dof(x)}, {apa.dof(y)}" for x, y in zip(a["df1_hf"], a["df2_hf"])],
        "p HF": [_p(p) for p in a["p_hf"]],
    })


def _posthoc_table(ph: pd.DataFrame, method: str) -> pd.DataFrame:
    rows = ph[ph["method"] == method]
    return pd.DataFrame({
        "Family": rows["family"], "Comparison": rows["level_a"] + " - " + rows["level_b"],
        "Diff": [number(x) for x in rows["diff"]],
        "95% CI": [f"[{number(a)}, {number(b)}]" for a, b in zip(rows["ci_low"], rows["ci_high"])],
        rows["statistic"].iloc[0] if len(rows) else "stat": [f"{x:.2f}" for x in rows["value"]],
        "df": [str(int(x)) for x in rows["df"]],
        "p": [_p(p) for p in rows["p"]],
        "dz": [f"{x:.2f}" for x in rows["dz"]], "": [apa.stars(p) for p in rows["p"]],
    })


def _glance_table(results) -> pd.DataFrame:
    """Measure x effect: the reported F test, one line each (simple effects left to the sections)."""
    rows = []
    for res in results:
        for _, r in res.anova[res.anova["kind"] != "simple"].iterrows():
            rows.append({"Measure": res.data.measure.label, "n": int(r["n"]), "Effect": r["effect"],
                         "Result": apa.effect_sentence(r), "": apa.stars(r["p_rep"])})
    return pd.DataFrame(rows)


def _pair_sentences(ph: pd.DataFrame, method: str, alpha: float, unit: str) -> list[str]:
    """One sentence per significant pair, e.g. 'task=line: none > c3, diff = 2.80 s, ...'."""
    rows = ph[(ph["method"] == method) & (ph["p"] < alpha)]
    out = []
    for r in rows.itertuples():
        hi, lo = (r.level_a, r.level_b) if r.diff > 0 else (r.level_b, r.level_a)
        sign = 1 if r.diff > 0 else -1
        ci = sorted((sign * r.ci_low, sign * r.ci_high))
        where = ("within " + r.family.split(" within ", 1)[1] if " within " in r.family
                 else f"{r.family}, main effect")
        out.append(f"{where}: {hi} > {lo}, difference = {number(abs(r.diff))}{unit}, 95% CI "
                   f"[{number(ci[0])}, {number(ci[1])}], q({r.k}, {r.df}) = {r.value:.2f}, "
                   f"{apa.p_value(r.p)}")
    return out or [f"no pair differs at alpha = {alpha:g}"]


def methods_paragraph(summary) -> str:
    """A ready-to-edit description of the analysis, with this study's design and choices."""
    d, opt = summary.aggregation.design, summary.options
    sizes = " x ".join(str(len(lv)) for lv in d.levels)
    names = " x ".join(f"{f} ({', '.join(lv)})" for f, lv in zip(d.factors, d.levels))
    corr = {"auto": "Where Mauchly's test indicated a violation of sphericity, degrees of freedom "
                    "were corrected with the Greenhouse-Geisser estimate.",
            "gg": "Degrees of freedom were corrected with the Greenhouse-Geisser estimate.",
            "hf": "Degrees of freedom were corrected with the Huynh-Feldt estimate.",
            "none": "No sphericity correction was applied."}[opt.correction]
    err = ("the error term of the corresponding repeated-measures effect" if opt.posthoc_error
           == "pooled" else "the standard error of each paired difference (df = n - 1)")
    simple = summary.results[0].simple_factor
    text = (f"Each participant's trials were averaged per condition (practice trials and "
            f"aborted attempts excluded). The measures were analysed with "
            + (f"one-way repeated-measures ANOVAs with the within-subject factor {names}. "
               if len(d.factors) == 1 else
               f"{sizes} repeated-measures ANOVAs with the within-subject factors {names}. ")
            + f"{corr} "
            f"Effect sizes are partial and generalised eta squared. Pairwise comparisons used "
            f"Tukey's HSD with {err}")
    if simple:
        text += f", for the main effects with more than two levels and for {simple} within each "
        text += "level of the other factor" + ("s" if len(d.factors) > 2 else "")
    return text + f"; alpha = {opt.alpha:g}."


def _descriptive_table(desc: pd.DataFrame, factors) -> pd.DataFrame:
    out = desc[list(factors)].astype(str).copy()
    for col, name in (("mean", "M"), ("sd", "SD"), ("se", "SE"), ("se_within", "SE within")):
        out[name] = [number(x) for x in desc[col]]
    out["n"] = desc["n"].astype(int)
    out["trials"] = desc["trials"].astype(int)
    return out


def _exclusion_lines(measures) -> list[str]:
    """One line per distinct exclusion list; measures sharing one are named together."""
    by_list: dict[str, list[str]] = {}
    for md in measures:
        if md.excluded:
            text = "; ".join(f"{p} ({', '.join(c)})" for p, c in sorted(md.excluded.items()))
            by_list.setdefault(text, []).append(md.measure.label)
    out = []
    for text, labels in by_list.items():
        who = "all measures" if len(labels) == len(measures) else ", ".join(labels)
        out.append(f"excluded for missing cells ({who}): {text}")
    return out


def blocks(summary) -> list[tuple]:
    opt, agg = summary.options, summary.aggregation
    method = f"tukey_{opt.posthoc_error}"
    b: list[tuple] = [("h1", f"Analysis of study '{summary.study}'")]
    sim = {"all": "all sessions are simulated", "none": "no session is simulated",
           "some": "some sessions are simulated"}[summary.simulated]
    b.append(("p", f"Data: {summary.path} - {summary.sessions} session(s), "
                   f"{len(summary.participants)} participant(s) ("
                   + ", ".join(f"{v} {k}" for k, v in sorted(summary.session_status.items()))
                   + f"); {sim}. Design: "
              + " x ".join(f"{f} ({', '.join(lv)})" for f, lv in zip(agg.design.factors,
                                                                     agg.design.levels))
              + f", all within-subject. Generated {dt.datetime.now().isoformat(timespec='seconds')}."))

    b.append(("h2", "Results at a glance"))
    b.append(("table", _glance_table(summary.results)))

    b.append(("h2", "Trials and exclusions"))
    c = agg.counts
    items = [f"{c['trials_total']} trials recorded; {c['excluded_practice']} practice trials excluded"]
    items += [f"{v} {k.removeprefix('excluded_')} trials excluded" for k, v in c.items()
              if k.startswith("excluded_") and k != "excluded_practice"]
    if c["included_timeouts"]:
        items.append(f"{c['included']} trials analysed, {c['included_timeouts']} of them timed out "
                     "(a timeout keeps its deviation and its time, which is the time limit: times "
                     "are censored there)")
    else:
        items.append(f"{c['included']} trials analysed, none timed out")
    items.append("each participant's value in a cell is the mean over its repetitions")
    if agg.without_main:
        items.append("recorded but without any completed main trial (left out): "
                     + ", ".join(agg.without_main))
    items += _exclusion_lines(agg.measures)
    absent = [KNOWN[m].label if m in KNOWN else m for m, why in agg.skipped.items()]
    if absent:
        items.append("not recorded in this study: " + ", ".join(absent))
    items += [f"{m}: not analysed - {why}" for m, why in summary.failures.items()]
    items += [f"note: {n}" for n in summary.notes]
    shown = summary.problems[:MAX_PROBLEMS]
    items += [f"reader: {p}" for p in shown]
    if len(summary.problems) > len(shown):
        items.append(f"reader: ... and {len(summary.problems) - len(shown)} more problems "
                     "(run the storage reader on the folder for the full list)")
    b.append(("ul", items))

    for res in summary.results:
        m = res.data.measure
        b.append(("h2", m.axis_label))
        n = len(res.data.participants)
        b.append(("p", f"n = {n} participants with every cell."))
        if res.notes:
            b.append(("ul", res.notes))
        if m.column in summary.figures:
            bars = ("+-1 SE (between participants)" if opt.error_bars == "se" else
                    "+-1 within-subject SE (Cousineau-Morey)")
            b.append(("img", m.column, f"{m.label}: mean per condition, error bars {bars}; "
                      f"brackets: Tukey HSD ({opt.posthoc_error} error) "
                      f"p < {opt.alpha:g} (* < .05, ** < .01, *** < .001)."))
        b.append(("ul", [f"{_effect_words(r.effect).capitalize()}: {apa.effect_sentence(r)}."
                         for _, r in res.anova.iterrows()]))
        b.append(("h3", "Descriptives"))
        b.append(("table", _descriptive_table(res.descriptives, res.data.design.factors)))
        b.append(("h3", "ANOVA"))
        b.append(("table", _anova_table(res.anova)))
        if res.normality:
            nm = res.normality
            text = (f"Residuals (participant x cell, participant and cell means removed, "
                    f"N = {nm['n']}): Shapiro-Wilk W = {apa.bounded(nm['W'], 3)}, "
                    f"{apa.p_value(nm['p'])}")
            if nm["p"] < opt.alpha:
                text += (" - residuals depart from normality; read the paired-t/Holm line and "
                         "consider a transform (e.g. log time)")
            b.append(("p", text + "."))
        sph = res.anova[res.anova["df1"] > 1]
        if len(sph):
            b.append(("h3", "Sphericity"))
            b.append(("table", _sphericity_table(res.anova)))
        if not res.posthoc.empty:
            b.append(("h3", f"Post-hoc: Tukey HSD ({opt.posthoc_error} error)"))
            b.append(("ul", _pair_sentences(res.posthoc, method, opt.alpha,
                                            f" {m.unit}" if m.unit in ("s", "m") else "")))
            b.append(("table", _posthoc_table(res.posthoc, method)))
            b.append(("h3", "Robustness: paired t-tests, Holm-adjusted"))
            b.append(("table", _posthoc_table(res.posthoc, "paired_t_holm")))

    b.append(("h2", "Methods paragraph (to adapt for a paper)"))
    b.append(("p", methods_paragraph(summary)))
    b.append(("h2", "Methods and choices"))
    b.append(("ul", [
        "F tests: statsmodels AnovaRM on the participant x cell means (balanced data); sums of "
        "squares, Mauchly's test and epsilons from orthonormal contrasts (interactions: Kronecker "
        "product of the factors' contrasts), checked against AnovaRM's F.",
        f"Sphericity: Mauchly's test with R's chi-square approximation; Greenhouse-Geisser and "
        f"Huynh-Feldt (1976) epsilons; {POLICY[opt.correction]}; alpha = {opt.alpha:g}.",
        "Effect sizes: partial eta^2 = SS_effect / (SS_effect + SS_error); generalised eta^2 "
        "(Olejnik & Algina 2003) = SS_effect / (SS_effect + SS_subjects + all error SS).",
        f"Post-hoc: Tukey HSD with the studentized range distribution (scipy), error term: "
        f"{ERROR_TEXT[opt.posthoc_error]}. Families: each main effect with more than two levels, "
        f"and the simple effects of {summary.results[0].simple_factor or 'the factor'} within each "
        "level of the other factor(s). Tukey CIs are simultaneous 95% intervals.",
        "Robustness: paired t-tests within each family, Holm-adjusted p, unadjusted 95% CIs; "
        "dz = mean difference / SD of the differences.",
        PAPER_NOTE,
    ]))
    b.append(("h2", "Software"))
    b.append(("p", ", ".join(f"{k} {v}" for k, v in summary.versions.items())
              + (f"; protocol sha256 {', '.join(h[:12] for h in summary.protocol_hashes if h)}"
                 if any(summary.protocol_hashes) else "")))
    return b


def _md_table(df: pd.DataFrame) -> str:
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.astype(str).itertuples(index=False):
        lines.append("| " + " | ".join(v.replace("|", "/") for v in row) + " |")
    return "\n".join(lines)


def to_markdown(summary, bl) -> str:
    out = []
    for blk in bl:
        kind = blk[0]
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + blk[1])
        elif kind == "p":
            out.append(blk[1])
        elif kind == "ul":
            out.append("\n".join(f"- {x}" for x in blk[1]))
        elif kind == "table":
            out.append(_md_table(blk[1]))
        elif kind == "img":
            stem = summary.figures[blk[1]]["stem"]
            out.append(f"![{blk[2]}](figures/{stem}.png)\n\n*{blk[2]}*")
    return "\n\n".join(out) + "\n"


CSS = """body{font-family:system-ui,sans-serif;max-width:980px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.45}table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:.9em}
th,td{border-bottom:1px solid #ddd;padding:3px 8px;text-align:left;
font-variant-numeric:tabular-nums}th{background:#f4f4f4}figure{margin:1em 0}
figcaption{font-size:.85em;color:#555}.toc{columns:2;font-size:.9em}
h2{border-bottom:2px solid #0072B2;padding-bottom:2px;margin-top:2em}img{max-width:100%}"""


def to_html(summary, bl) -> str:
    e = html.escape
    out = []
    sections = [blk[1] for blk in bl if blk[0] == "h2"]
    toc = ("<nav><ul class='toc'>" + "".join(f"<li><a href='#s{i}'>{e(t)}</a></li>"
                                            for i, t in enumerate(sections)) + "</ul></nav>")
    h2 = 0
    for blk in bl:
        kind = blk[0]
        if kind == "h2":
            if h2 == 0:
                out.append(toc)  # after the title and data line, before the first section
            out.append(f"<h2 id='s{h2}'>{e(blk[1])}</h2>")
            h2 += 1
        elif kind in ("h1", "h3"):
            out.append(f"<{kind}>{e(blk[1])}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{e(blk[1])}</p>")
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in blk[1]) + "</ul>")
        elif kind == "table":
            out.append(blk[1].to_html(index=False, border=0, escape=True))
        elif kind == "img":
            data = base64.b64encode(summary.figures[blk[1]]["png"]).decode("ascii")
            out.append(f'<figure><img alt="{e(blk[2])}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{e(blk[2])}</figcaption></figure>")
    title = e(bl[0][1]) if bl else "Analysis"
    return (f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{title}</title>"
            f"<style>{CSS}</style></head><body>\n" + "\n".join(out) + "\n</body></html>\n")


def write(summary, out: Path) -> list[Path]:
    bl = blocks(summary)
    md, page = out / "report.md", out / "report.html"
    md.write_text(to_markdown(summary, bl), encoding="utf-8")
    page.write_text(to_html(summary, bl), encoding="utf-8")
    return [md, page]
