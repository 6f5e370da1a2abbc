"""RM-ANOVA against pingouin (to 1e-8) and a published textbook example."""
import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from statsmodels.stats.anova import AnovaRM

from analysis.rm_anova import AnalysisError, Design, rm_anova, wide_table
from analysis_data import design_of, long_data

TOL = dict(rtol=1e-8, atol=1e-10)


def _ours(d: pd.DataFrame, levels, correction="auto"):
    design = design_of(levels)
    return rm_anova(wide_table(d, design), design, correction)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("k", [3, 4])
def test_one_factor_matches_pingouin(seed, k):
    levels = {"assistance": [f"a{i}" for i in range(k)]}
    d = long_data(levels, n=11, seed=seed)
    row = _ours(d, levels).iloc[0]
    ref = pg.rm_anova(d, dv="value", within="assistance", subject="participant",
                      correction=True, detailed=True, effsize="np2").iloc[0]
    ng2 = pg.rm_anova(d, dv="value", within="assistance", subject="participant",
                      effsize="ng2").iloc[0]["ng2"]
    sph = pg.sphericity(d, dv="value", within="assistance", subject="participant")
    hf = pg.epsilon(d, dv="value", within="assistance", subject="participant", correction="hf")
    assert (row.df1, row.df2) == (ref["DF"], (k - 1) * 10)
    np.testing.assert_allclose(
        [row.F, row.p, row.ss, row.eta2_partial, row.eta2_generalized, row.eps_gg, row.p_gg,
         row.mauchly_W, row.mauchly_chi2, row.mauchly_p, row.eps_hf],
        [ref["F"], ref["p_unc"], ref["SS"], ref["np2"], ng2, ref["eps"], ref["p_GG_corr"],
         sph.W, sph.chi2, sph.pval, hf], **TOL)
    assert row.mauchly_df == sph.dof


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("levels", [
    {"assistance": ["none", "c1", "c3"], "task": ["line", "semicircle"]},
    {"assistance": ["none", "c1", "c3"], "task": ["line", "arc", "semicircle"]},
])
def test_two_factors_match_pingouin(seed, levels):
    d = long_data(levels, n=10, seed=seed)
    ours = _ours(d, levels)
    kw = dict(dv="value", within=list(levels), subject="participant")
    np2 = pg.rm_anova(d, effsize="np2", **kw)
    ng2 = pg.rm_anova(d, effsize="ng2", **kw)
    assert list(ours["effect"]) == ["assistance", "task", "assistance x task"]
    np.testing.assert_array_equal(ours["df1"], np2["ddof1"])
    np.testing.assert_array_equal(ours["df2"], np2["ddof2"])
    for ours_col, ref in [("F", np2["F"]), ("p", np2["p_unc"]), ("ss", np2["SS"]),
                          ("eta2_partial", np2["np2"]), ("eta2_generalized", ng2["ng2"]),
                          ("eps_gg", np2["eps"]), ("p_gg", np2["p_GG_corr"])]:
        np.testing.assert_allclose(ours[ours_col], ref, **TOL, err_msg=ours_col)
    # Mauchly for effects with > 1 df (pingouin reports NaN W for 2-level effects)
    multi = ours["df1"].to_numpy() > 1
    np.testing.assert_allclose(ours["mauchly_W"][multi], np2["W_spher"][multi], **TOL)
    np.testing.assert_allclose(ours["mauchly_p"][multi], np2["p_spher"][multi], **TOL)
    # interaction sphericity and Huynh-Feldt epsilons from pingouin's own functions
    inter = ours.iloc[2]
    sph = pg.sphericity(d, **kw)
    np.testing.assert_allclose([inter.mauchly_W, inter.mauchly_chi2, inter.mauchly_p],
                               [sph.W, sph.chi2, sph.pval], **TOL)
    for i, within in enumerate([["assistance"], ["task"], list(levels)]):
        hf = pg.epsilon(d, dv="value", within=within, subject="participant", correction="hf")
        np.testing.assert_allclose(ours["eps_hf"].iloc[i], hf, **TOL)


def test_field_2009_bushtucker_example():
    """Field (2009), Discovering Statistics Using SPSS, 3rd ed., ch. 13 (Bushtucker trial):
    8 celebrities x 4 animals, seconds to retch. Published: F(3, 21) = 3.79, p = .026;
    SS_M = 83.13, SS_R = 153.38; Mauchly's W = 0.136, chi^2(5) = 11.41, p = .047;
    GG epsilon = .533, HF epsilon = .666; GG-corrected F(1.60, 11.19), p = .063."""
    wide = pd.DataFrame({"stick_insect": [8, 9, 6, 5, 8, 7, 10, 12],
                         "kangaroo_testicle": [7, 5, 2, 3, 4, 5, 2, 6],
                         "fish_eye": [1, 2, 3, 1, 5, 6, 7, 8],
                         "witchetty_grub": [6, 5, 8, 9, 8, 7, 2, 1]})
    design = Design(("animal",), (tuple(wide.columns),))
    row = rm_anova(wide, design).iloc[0]
    assert (row.df1, row.df2) == (3, 21)
    # the published numbers are rounded: allow half a unit of their last digit
    def near(x, published, digits):
        return abs(x - published) <= 0.5 * 10.0**-digits + 1e-12
    assert near(row.F, 3.79, 2) and near(row.p, 0.026, 3)
    assert near(row.ss, 83.13, 2) and near(row.ss_error, 153.38, 2)
    assert near(row.mauchly_W, 0.136, 3) and near(row.mauchly_chi2, 11.41, 2)
    assert row.mauchly_df == 5 and near(row.mauchly_p, 0.047, 3)
    assert near(row.eps_gg, 0.533, 3) and near(row.eps_hf, 0.666, 3)
    assert near(row.df1_rep, 1.60, 2) and near(row.df2_rep, 11.19, 2)
    assert row.correction == "gg" and near(row.p_rep, 0.063, 3)


def test_three_factors_match_statsmodels_directly():
    levels = {"a": ["x", "y"], "b": ["p", "q", "r"], "c": ["u", "v"]}
    d = long_data(levels, n=8, seed=5)
    ours = _ours(d, levels)
    ref = AnovaRM(d, "value", "participant", within=list(levels)).fit().anova_table
    assert len(ours) == 7
    np.testing.assert_allclose(ours["F"], ref["F Value"], **TOL)
    np.testing.assert_allclose(ours["df2"], ref["Den DF"])
    # partial eta^2 from F: F df1 / (F df1 + df2)
    np.testing.assert_allclose(ours["eta2_partial"],
                               ours["F"] * ours["df1"] / (ours["F"] * ours["df1"] + ours["df2"]), **TOL)
    assert (ours["eta2_generalized"] < ours["eta2_partial"]).all()


def test_correction_policy():
    levels = {"assistance": ["a", "b", "c", "d"]}
    d = long_data(levels, n=12, seed=3)
    auto = _ours(d, levels, "auto").iloc[0]
    expected = "gg" if auto.mauchly_p < 0.05 else "none"
    assert auto.correction == expected
    gg = _ours(d, levels, "gg").iloc[0]
    hf = _ours(d, levels, "hf").iloc[0]
    none = _ours(d, levels, "none").iloc[0]
    assert gg.p_rep == gg.p_gg and np.isclose(gg.df1_rep, 3 * gg.eps_gg)
    assert hf.p_rep == hf.p_hf and np.isclose(hf.df2_rep, 33 * hf.eps_hf)
    np.testing.assert_allclose([gg.df1_gg, gg.df2_gg, gg.df1_hf, gg.df2_hf],
                               [3 * gg.eps_gg, 33 * gg.eps_gg, 3 * gg.eps_hf, 33 * gg.eps_hf])
    assert none.p_rep == none.p and none.df1_rep == 3
    assert gg.eps_gg <= hf.eps_hf <= 1.0


def test_two_level_effect_needs_no_correction():
    levels = {"assistance": ["none", "c1"], "task": ["line", "arc", "semicircle"]}
    t = _ours(long_data(levels, n=6, seed=1), levels, "gg")
    two = t[t["effect"] == "assistance"].iloc[0]
    assert two.eps_gg == 1.0 and np.isnan(two.mauchly_W) and two.correction == "none"
    assert t[t["effect"] == "task"].iloc[0].correction == "gg"


def test_mauchly_not_computable_with_fewer_participants_than_contrasts():
    levels = {"assistance": ["a", "b", "c", "d", "e"]}
    row = _ours(long_data(levels, n=4, seed=2), levels).iloc[0]
    assert np.isnan(row.mauchly_p)
    assert row.correction == "gg"          # untestable counts as violated under "auto"
    assert np.isfinite(row.p_gg) and row.p_gg >= row.p


def test_bad_inputs_give_clear_errors():
    levels = {"assistance": ["a", "b", "c"]}
    d = long_data(levels, n=5, seed=0)
    design = design_of(levels)
    with pytest.raises(AnalysisError, match="at least 2 participants"):
        rm_anova(wide_table(d[d.participant == "P00"], design), design)
    with pytest.raises(AnalysisError, match="correction must be one of"):
        rm_anova(wide_table(d, design), design, correction="sometimes")
    with pytest.raises(AnalysisError, match=r"participants \['P01'\] lack some cells"):
        wide_table(d[~((d.participant == "P01") & (d.assistance == "b"))], design)
    flat = d.assign(value=1.0)
    with pytest.raises(AnalysisError, match="do not vary within participants"):
        rm_anova(wide_table(flat, design), design)
