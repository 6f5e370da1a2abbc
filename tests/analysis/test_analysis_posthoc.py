"""Tukey HSD (pooled and paired error), Holm t-tests, simple effects."""
import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats
from statsmodels.stats.multitest import multipletests

from analysis import posthoc
from analysis.aggregate import Measure, MeasureData
from analysis.rm_anova import rm_anova, wide_table
from analysis.stats import Options, analyse
from analysis_data import design_of, long_data


def _table(levels, n=10, seed=0):
    d = long_data(levels, n=n, seed=seed)
    return wide_table(d, design_of(levels))


def test_two_levels_tukey_pooled_equals_the_f_test():
    """With k = 2 the studentized range reduces to |t|: q^2 / 2 = F, same p."""
    levels = {"assistance": ["none", "c1"]}
    table = _table(levels, seed=4)
    row = posthoc.tukey(table, "pooled").iloc[0]
    f_row = rm_anova(table, design_of(levels)).iloc[0]
    assert row.df == f_row.df2
    np.testing.assert_allclose(row.value**2 / 2, f_row.F, rtol=1e-10)
    np.testing.assert_allclose(row.p, f_row.p, rtol=1e-7)


def test_two_levels_tukey_paired_equals_paired_t():
    table = _table({"assistance": ["none", "c1"]}, seed=6)
    row = posthoc.tukey(table, "paired").iloc[0]
    ref = stats.ttest_rel(table["none"], table["c1"])
    assert row.df == len(table) - 1
    np.testing.assert_allclose(row.value / np.sqrt(2), abs(ref.statistic), rtol=1e-10)
    np.testing.assert_allclose(row.p, ref.pvalue, rtol=1e-7)
    ci = ref.confidence_interval(0.95)
    np.testing.assert_allclose([row.ci_low, row.ci_high], [ci.low, ci.high], rtol=1e-6)


def test_pooled_tukey_uses_the_rm_anova_error_term():
    levels = {"assistance": ["none", "c1", "c3"]}
    d = long_data(levels, n=9, seed=2)
    table = wide_table(d, design_of(levels))
    aov = pg.rm_anova(d, dv="value", within="assistance", subject="participant", detailed=True)
    ms_err, df_err = aov.loc[1, "MS"], aov.loc[1, "DF"]
    out = posthoc.tukey(table, "pooled")
    assert len(out) == 3 and set(out["df"]) == {df_err} and set(out["k"]) == {3}
    n = len(table)
    for r in out.itertuples():
        diff = table[r.level_a].mean() - table[r.level_b].mean()
        q = abs(diff) / np.sqrt(ms_err / n)
        np.testing.assert_allclose([r.diff, r.value], [diff, q], rtol=1e-10)
        np.testing.assert_allclose(r.p, stats.studentized_range.sf(q, 3, df_err), rtol=1e-8)
        half = stats.studentized_range.ppf(0.95, 3, df_err) * np.sqrt(ms_err / n)
        np.testing.assert_allclose([r.ci_low, r.ci_high], [diff - half, diff + half], rtol=1e-6)
        assert (r.p < 0.05) == (r.ci_low > 0 or r.ci_high < 0)  # CI and test agree
    assert "(k-1)(n-1)" in out["error_term"].iloc[0]


def test_paired_tukey_uses_each_pairs_differences():
    table = _table({"assistance": ["none", "c1", "c3"]}, n=8, seed=7)
    out = posthoc.tukey(table, "paired")
    for r in out.itertuples():
        d = table[r.level_a] - table[r.level_b]
        se = d.std(ddof=1) / np.sqrt(len(d))
        np.testing.assert_allclose(r.se, se, rtol=1e-10)
        np.testing.assert_allclose(r.p, stats.studentized_range.sf(np.sqrt(2) * abs(d.mean()) / se,
                                                                   3, 7), rtol=1e-8)
        assert r.df == 7 and r.method == "tukey_paired"


def test_holm_matches_statsmodels_and_t_tests_are_paired():
    table = _table({"assistance": ["a", "b", "c", "d"]}, n=12, seed=8)
    out = posthoc.paired_holm(table)
    assert len(out) == 6
    for r in out.itertuples():
        ref = stats.ttest_rel(table[r.level_a], table[r.level_b])
        np.testing.assert_allclose([r.value, r.p_unadjusted], [ref.statistic, ref.pvalue], rtol=1e-10)
    ref_holm = multipletests(out["p_unadjusted"], method="holm")[1]
    np.testing.assert_allclose(out["p"], ref_holm, rtol=1e-12)
    np.testing.assert_allclose(posthoc.holm([0.01, 0.04, 0.03, 0.2]),
                               multipletests([0.01, 0.04, 0.03, 0.2], method="holm")[1])


def test_simple_effects_are_one_way_anovas_within_each_level():
    levels = {"assistance": ["none", "c1", "c3"], "task": ["line", "semicircle"]}
    d = long_data(levels, n=10, seed=3)
    md = MeasureData(Measure("value", "value"), design_of(levels),
                     d.assign(n_trials=1), excluded={})
    res = analyse(md, Options(posthoc_error="pooled"))
    assert res.simple_factor == "assistance"
    simple = res.anova[res.anova["kind"] == "simple"].set_index("effect")
    assert list(simple.index) == ["assistance within task=line", "assistance within task=semicircle"]
    for task in levels["task"]:
        sub = d[d.task == task]
        ref = pg.rm_anova(sub, dv="value", within="assistance", subject="participant", detailed=True)
        row = simple.loc[f"assistance within task={task}"]
        np.testing.assert_allclose([row.F, row.p], [ref.loc[0, "F"], ref.loc[0, "p_unc"]], rtol=1e-8)
        fam = res.posthoc[(res.posthoc["family"] == f"assistance within task={task}")
                          & (res.posthoc["method"] == "tukey_pooled")]
        assert len(fam) == 3 and set(fam["df"]) == {ref.loc[1, "DF"]}
    # the main effect family averages over task
    main = res.posthoc[(res.posthoc["family"] == "assistance") & (res.posthoc["method"] == "tukey_pooled")]
    m = d.groupby("assistance")["value"].mean()
    row = main[(main.level_a == "none") & (main.level_b == "c3")].iloc[0]
    np.testing.assert_allclose(row["diff"], m["none"] - m["c3"], rtol=1e-10)
    # ... and its error term is the assistance x participant MS of the two-way ANOVA:
    # q = |diff| / sqrt(MS_AxS / (n b)), df = (a-1)(n-1)
    a_row = res.anova[res.anova.effect == "assistance"].iloc[0]
    np.testing.assert_allclose(row["value"], abs(row["diff"]) / np.sqrt(a_row.ms_error / (10 * 2)),
                               rtol=1e-10)
    assert row["df"] == a_row.df2 == 18
    # 2-level task has no main-effect family; Holm line present for every family
    assert "task" not in set(res.posthoc["family"])
    assert set(res.posthoc["method"]) == {"tukey_pooled", "paired_t_holm"}


def test_tukey_rejects_bad_arguments():
    with pytest.raises(ValueError, match="error must be one of"):
        posthoc.tukey(_table({"a": ["x", "y", "z"]}), "mixed")
    with pytest.raises(ValueError, match="at least 2 participants"):
        posthoc.tukey(pd.DataFrame({"x": [1.0], "y": [2.0]}), "pooled")


def test_residual_normality_is_shapiro_on_the_double_centred_table():
    from analysis.stats import residual_normality
    table = _table({"assistance": ["none", "c1", "c3"]}, n=10, seed=9)
    y = table.to_numpy()
    r = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()
    ref = stats.shapiro(r.ravel())
    out = residual_normality(table)
    assert out["n"] == 30
    np.testing.assert_allclose([out["W"], out["p"]], [ref.statistic, ref.pvalue], rtol=1e-12)
    np.testing.assert_allclose(r.sum(axis=0), 0, atol=1e-9)  # cell effects removed


def test_a_flat_simple_effect_is_noted_not_fatal():
    levels = {"assistance": ["none", "c1", "c3"], "task": ["line", "semicircle"]}
    d = long_data(levels, n=8, seed=4)
    d.loc[d.task == "line", "value"] = 5.0        # e.g. a ceiling: every line trial the same
    md = MeasureData(Measure("value", "value"), design_of(levels), d.assign(n_trials=1), excluded={})
    res = analyse(md, Options())
    assert set(res.anova["effect"]) >= {"assistance", "assistance within task=semicircle"}
    assert "assistance within task=line" not in set(res.anova["effect"])
    assert len(res.notes) == 1 and "task=line: not tested" in res.notes[0]
    assert "assistance within task=line" not in set(res.posthoc["family"])
