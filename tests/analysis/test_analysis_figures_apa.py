"""Figures show the descriptives and the significant pairs; APA strings are formatted right."""
import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from matplotlib.container import BarContainer  # noqa: E402

from analysis import apa  # noqa: E402
from analysis.aggregate import Measure, MeasureData  # noqa: E402
from analysis.figures import bar_figure  # noqa: E402
from analysis.stats import Options, analyse  # noqa: E402
from analysis_data import design_of, long_data  # noqa: E402


def _result(levels, seed=0, effect=2.0, measure=Measure("duration_s", "Time", "s")):
    d = long_data(levels, n=12, seed=seed, effect=effect)
    d["value"] += 20  # positive, like times
    md = MeasureData(measure, design_of(levels), d.assign(n_trials=1), excluded={})
    return analyse(md, Options())


def _bars(fig):
    ax = fig.axes[0]
    return [b for c in ax.containers if isinstance(c, BarContainer) for b in c], ax


def test_bars_are_the_cell_means_grouped_by_task_with_brackets_for_significant_pairs():
    levels = {"assistance": ["none", "c1", "c3"], "task": ["line", "semicircle"]}
    res = _result(levels, seed=1, effect=3.0)
    fig = bar_figure(res, "tukey_pooled", labels={"assistance": {"c1": "assist (c1)"}})
    bars, ax = _bars(fig)
    assert len(bars) == 6
    desc = res.descriptives
    # bar order: each task group, assistance levels inside it
    expected = [desc[(desc.task == t) & (desc.assistance == a)]["mean"].iloc[0]
                for t in levels["task"] for a in levels["assistance"]]
    np.testing.assert_allclose([b.get_height() for b in bars], expected, rtol=1e-12)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["line", "semicircle"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["none", "assist (c1)", "c3"]
    sig = res.posthoc[(res.posthoc.kind == "simple") & (res.posthoc.method == "tukey_pooled")
                      & (res.posthoc.p < 0.05)]
    stars = [t.get_text() for t in ax.texts]
    assert len(stars) == len(sig) > 0
    assert sorted(stars) == sorted(apa.stars(p) for p in sig["p"])
    # error bars are +-1 SE: each cap line pair spans 2 SE
    caps = [line for c in ax.containers if isinstance(c, BarContainer) and c.errorbar
            for line in c.errorbar.lines[2]]
    spans = sorted(np.ptp(seg[:, 1]) for lc in caps for seg in lc.get_segments())
    np.testing.assert_allclose(spans, sorted(2 * desc["se"]), rtol=1e-9)


def test_no_brackets_without_significant_pairs_and_deviation_in_mm():
    levels = {"assistance": ["none", "c1", "c3"]}
    res = _result(levels, seed=2, effect=0.0,
                  measure=Measure("mean_deviation_m", "Mean deviation", "m", "mm", 1000.0))
    fig = bar_figure(res, "tukey_pooled")
    bars, ax = _bars(fig)
    tukey = res.posthoc[res.posthoc.method == "tukey_pooled"]
    assert len(ax.texts) == int((tukey.p < 0.05).sum())
    np.testing.assert_allclose([b.get_height() for b in bars], 1000 * res.descriptives["mean"])
    assert ax.get_ylabel() == "Mean deviation (mm)"


@pytest.mark.parametrize("p, text", [(0.0111, "p = .011"), (0.0004, "p < .001"), (0.5, "p = .500"),
                                     (1.0, "p = 1.000"), (float("nan"), "p = n/a")])
def test_p_values(p, text):
    assert apa.p_value(p) == text


def test_effect_sentence_in_the_issue_style_and_with_correction():
    row = pd.Series(dict(df1_rep=2.0, df2_rep=16.0, F=6.1, p_rep=0.0109, eta2_partial=0.4321,
                         eta2_generalized=0.12, correction="none", eps_gg=0.9, eps_hf=1.0))
    assert apa.effect_sentence(row) == ("F(2, 16) = 6.10, p = .011, partial eta^2 = .43, "
                                        "generalised eta^2 = .12")
    row.update(pd.Series(dict(df1_rep=1.4234, df2_rep=11.387, correction="gg", eps_gg=0.7117)))
    assert apa.effect_sentence(row) == ("F(1.42, 11.39) = 6.10, p = .011, partial eta^2 = .43, "
                                        "generalised eta^2 = .12 (Greenhouse-Geisser corrected, "
                                        "epsilon = .71)")


def test_numbers_and_stars():
    assert [apa.number(x) for x in (20.734, 0.0213, 1234.5, 0.0, 2e-7)] == \
        ["20.7", "0.0213", "1234", "0", "2.00e-07"]
    assert [apa.stars(p) for p in (0.0001, 0.005, 0.04, 0.2)] == ["***", "**", "*", "n.s."]
