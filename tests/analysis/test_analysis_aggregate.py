"""Trials -> participant x cell means: exclusions, counts, missing cells."""
import numpy as np
import pandas as pd
import pytest

from analysis.aggregate import Measure, aggregate, default_measures, descriptives, design_factors
from analysis.rm_anova import AnalysisError


def _trials():
    """2 participants x assistance(none, c1) x task(line, arc) x 2 repetitions, plus extras."""
    rows = []
    for p, offset in (("P01", 0.0), ("P02", 10.0)):
        rows.append(dict(participant=p, block="practice", status="completed", assistance="none",
                         task="practice", duration_s=999.0))
        for a_i, a in enumerate(("none", "c1")):
            for t_i, t in enumerate(("line", "arc")):
                for rep in range(2):
                    last = rep == 1
                    rows.append(dict(participant=p, block="main", status="completed", assistance=a,
                                     task=t, duration_s=offset + 10 * a_i + t_i + rep,
                                     rating_intelligence=3.0 + a_i if last else np.nan))
        rows.append(dict(participant=p, block="main", status="aborted", assistance="c1",
                         task="arc", duration_s=500.0))
    rows.append(dict(participant="P02", block="main", status="timeout", assistance="none",
                     task="line", duration_s=60.0))
    return pd.DataFrame(rows)


def test_practice_and_aborted_excluded_timeouts_kept_and_counted():
    agg = aggregate(_trials(), ["assistance", "task"], [Measure("duration_s", "time", "s")])
    c = agg.counts
    assert c["trials_total"] == 21 and c["excluded_practice"] == 2 and c["excluded_aborted"] == 2
    assert c["included"] == 17 and c["included_timeouts"] == 1
    means = agg.measures[0].cell_means.set_index(["participant", "assistance", "task"])
    # mean over repetitions: P01 c1/arc = mean(10+1+0, 10+1+1); aborted 500 not in it
    assert means.loc[("P01", "c1", "arc"), "value"] == pytest.approx(11.5)
    assert means.loc[("P01", "c1", "arc"), "n_trials"] == 2
    # the timeout is a third repetition for P02 none/line: mean(10, 11, 60)
    assert means.loc[("P02", "none", "line"), "value"] == pytest.approx(27.0)
    assert agg.design.levels == (("c1", "none"), ("arc", "line"))   # sorted without a protocol
    assert agg.without_main == []
    withdrawn = pd.concat([_trials(), pd.DataFrame([dict(participant="P03", block="practice",
                                                         status="completed", assistance="none",
                                                         task="practice", duration_s=5.0)])])
    assert aggregate(withdrawn, ["assistance", "task"]).without_main == ["P03"]


def test_questionnaire_cells_average_only_answered_trials():
    agg = aggregate(_trials(), ["assistance", "task"],
                    [Measure("rating_intelligence", "rating")])
    means = agg.measures[0].cell_means
    assert set(means["n_trials"]) == {1}
    assert means.loc[(means.participant == "P01") & (means.assistance == "c1"), "value"].eq(4.0).all()


def test_missing_cell_excludes_the_participant_from_that_measure_only():
    t = _trials()
    # P02 never answered the rating in c1/line; duration there is complete
    t.loc[(t.participant == "P02") & (t.assistance == "c1") & (t.task == "line"),
          "rating_intelligence"] = np.nan
    agg = aggregate(t, ["assistance", "task"], [Measure("duration_s", "t"),
                                                Measure("rating_intelligence", "r")])
    dur, rating = agg.measures
    assert dur.excluded == {} and dur.participants == ["P01", "P02"]
    assert rating.excluded == {"P02": ["assistance=c1, task=line"]}
    assert rating.participants == ["P01"]
    d = descriptives(rating)
    assert set(d["n"]) == {1} and len(d) == 4


def test_level_order_follows_the_protocol_and_absent_measures_are_skipped():
    agg = aggregate(_trials(), ["assistance", "task"], None,
                    levels={"assistance": ["none", "c1"], "task": ["line", "arc"]})
    assert agg.design.levels == (("none", "c1"), ("line", "arc"))
    analysed = [m.measure.column for m in agg.measures]
    assert analysed == ["duration_s", "rating_intelligence"]
    assert agg.skipped["tlx_raw"] == "column not in trials.csv"
    d = descriptives(agg.measures[0])
    assert list(zip(d.assistance, d.task)) == [("none", "line"), ("none", "arc"),
                                               ("c1", "line"), ("c1", "arc")]


def test_extra_likert_items_become_measures():
    names = [m.column for m in default_measures(["duration_s", "rating_helpful", "rating_intelligence"])]
    assert names.index("rating_helpful") == names.index("rating_intelligence") + 1


def test_task_is_added_as_a_factor_when_it_varies():
    factors, notes = design_factors(_trials(), ["assistance"])
    assert factors == ["assistance", "task"] and "task" in notes[0]
    same, none = design_factors(_trials(), ["assistance", "task"])
    assert same == ["assistance", "task"] and none == []


def test_bad_tables_give_clear_errors():
    t = _trials()
    with pytest.raises(AnalysisError, match=r"no column\(s\) \['difficulty'\]"):
        aggregate(t, ["assistance", "difficulty"])
    with pytest.raises(AnalysisError, match="single level"):
        aggregate(t[t.assistance == "none"], ["assistance", "task"])
    with pytest.raises(AnalysisError, match="no completed or timed-out main trials"):
        aggregate(t[t.block == "practice"], ["assistance"])
    broken = t.copy()
    broken.loc[5, "assistance"] = None
    with pytest.raises(AnalysisError, match="factor column 'assistance' is empty"):
        aggregate(broken, ["assistance", "task"])
    with pytest.raises(AnalysisError, match="declares no within-subject factors"):
        design_factors(t, [])


def test_within_subject_se_is_cousineau_morey():
    agg = aggregate(_trials(), ["assistance", "task"], [Measure("duration_s", "t")])
    md = agg.measures[0]
    cm = md.cell_means.copy()
    # by hand: centre each participant on the grand mean, SE per cell, times sqrt(K/(K-1))
    grand = cm["value"].mean()
    cm["norm"] = [v - cm.loc[cm.participant == p, "value"].mean() + grand
                  for p, v in zip(cm.participant, cm["value"])]
    d = descriptives(md)
    for _, row in d.iterrows():
        cell = cm[(cm.assistance == row.assistance) & (cm.task == row.task)]["norm"]
        assert row.se_within == pytest.approx(cell.std(ddof=1) / np.sqrt(2) * np.sqrt(4 / 3))
    # P02 is 10 s slower everywhere: between-participant SE is large, within-subject SE not
    assert (d["se_within"] < d["se"]).all()
