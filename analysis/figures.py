"""Bar charts like the paper's Fig. 4 and 5: one bar per condition, grouped by task,
SE error bars, brackets over the significant post-hoc pairs within each group."""
from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never opens a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from analysis.apa import stars  # noqa: E402
from analysis.stats import MeasureResult  # noqa: E402

# Okabe-Ito: distinguishable with the common colour-vision deficiencies.
PALETTE = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000"]


def _groups(res: MeasureResult):
    """(bar factor, its levels, [(group label, post-hoc family, {level: descriptives row})])."""
    design, desc = res.data.design, res.descriptives
    bar = res.simple_factor or design.factors[0]
    levels = design.levels[design.factors.index(bar)]
    others = [f for f in design.factors if f != bar]
    if not others:
        return bar, levels, [("", bar, {str(r[bar]): r for _, r in desc.iterrows()})]
    groups = []
    for key, sub in desc.groupby(others, sort=False):
        key = key if isinstance(key, tuple) else (key,)
        family = f"{bar} within " + ", ".join(f"{f}={v}" for f, v in zip(others, key))
        groups.append((", ".join(str(k) for k in key), family,
                       {str(r[bar]): r for _, r in sub.iterrows()}))
    return bar, levels, groups


def _brackets(res: MeasureResult, family: str, method: str, alpha: float):
    """Significant pairs of one family; a two-level one-factor design uses its F test."""
    ph = res.posthoc
    if ph.empty:
        if len(res.data.design.factors) == 1 and len(res.data.design.levels[0]) == 2:
            row = res.anova.iloc[0]
            lv = res.data.design.levels[0]
            return [(lv[0], lv[1], row["p_rep"])] if row["p_rep"] < alpha else []
        return []
    rows = ph[(ph["family"] == family) & (ph["method"] == method) & (ph["p"] < alpha)]
    return [(r.level_a, r.level_b, r.p) for r in rows.itertuples()]


def bar_figure(res: MeasureResult, method: str, alpha: float = 0.05,
               labels: dict[str, dict[str, str]] | None = None, error_bars: str = "se"):
    """labels: factor -> level -> display label (the protocol's), for the legend;
    error_bars: "se" (between participants) or "within" (descriptives' se_within)."""
    se_col = {"se": "se", "within": "se_within"}[error_bars]
    bar, levels, groups = _groups(res)
    names = (labels or {}).get(bar, {})
    scale = res.data.measure.plot_scale
    n_bars = len(levels)
    width = 0.8 / n_bars
    # Fixed margins in inches (constrained layout costs more than the drawing itself).
    plot_w = 0.45 * n_bars * len(groups) + 0.4 * len(groups)
    longest = max([len(bar)] + [len(names.get(str(lv), str(lv))) for lv in levels])
    left, right, legend_w = 0.85, 0.1, 0.45 + 0.075 * longest
    fig_w = left + plot_w + legend_w + right
    fig = plt.figure(figsize=(fig_w, 3.4))
    ax = fig.add_axes((left / fig_w, 0.6 / 3.4, plot_w / fig_w, 2.45 / 3.4))
    top, bottom = 0.0, 0.0
    for g, (label, family, rows) in enumerate(groups):
        xs = g + (np.arange(n_bars) - (n_bars - 1) / 2) * width
        means = np.array([rows[str(lv)]["mean"] for lv in levels], dtype=float) * scale
        ses = np.array([rows[str(lv)][se_col] for lv in levels], dtype=float) * scale
        for i, lv in enumerate(levels):
            ax.bar(xs[i], means[i], width * 0.92, yerr=ses[i], capsize=3,
                   color=PALETTE[i % len(PALETTE)], label=names.get(str(lv), str(lv)) if g == 0 else None,
                   error_kw={"elinewidth": 1})
        heights = means + np.nan_to_num(ses)
        top = max(top, float(np.nanmax(heights)))
        bottom = min(bottom, float(np.nanmin(means - np.nan_to_num(ses))))
        pos = {str(lv): i for i, lv in enumerate(levels)}
        span = max(float(np.nanmax(np.abs(heights))), 1e-12)
        level_y = float(np.nanmax(heights)) + 0.06 * span
        for a, b, p in sorted(_brackets(res, family, method, alpha),
                              key=lambda t: abs(pos[t[0]] - pos[t[1]])):
            x0, x1 = xs[pos[a]], xs[pos[b]]
            h = 0.03 * span
            ax.plot([x0, x0, x1, x1], [level_y, level_y + h, level_y + h, level_y], color="k", lw=0.8)
            ax.text((x0 + x1) / 2, level_y + h, stars(p), ha="center", va="bottom", fontsize=9)
            level_y += 0.12 * span
        top = max(top, level_y)
    others = [f for f in res.data.design.factors if f != bar]
    if others:
        ax.set_xticks(range(len(groups)), [g[0] for g in groups])
        ax.set_xlabel(" x ".join(others))
    else:
        ax.set_xticks([])
    ax.set_ylabel(res.data.measure.plot_label)
    ax.set_ylim(bottom * 1.08, top * 1.08 if top > 0 else 1)
    ax.spines[["top", "right"]].set_visible(False)
    ax.legend(title=bar, frameon=False, fontsize=8, title_fontsize=8,
              loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(res.data.measure.label, fontsize=10)
    return fig


def save(fig, folder: Path, stem: str) -> dict[str, bytes]:
    """Write stem.png and stem.svg; return the PNG bytes for embedding."""
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150)
    png = buf.getvalue()
    (folder / f"{stem}.png").write_bytes(png)
    # real <text> in the SVG, so labels stay editable in Inkscape/Illustrator for a paper
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig.savefig(folder / f"{stem}.svg", format="svg")
    plt.close(fig)
    return {"png": png}
