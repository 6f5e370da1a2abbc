"""`constraint-study analyze` end to end, on studies in the storage layout."""
import base64
import re
from pathlib import Path

import pandas as pd
import pytest

from analysis.synthetic import SyntheticStudy, default_means, write_study
from app.cli import main

APA = re.compile(r"F\((\d+(?:\.\d\d)?), (\d+(?:\.\d\d)?)\) = \d+\.\d\d, p (?:= \.\d{3}|< \.001), "
                 r"partial eta\^2 = -?\.\d\d")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    spec = SyntheticStudy(participants=9, repetitions=2, aborted_per_participant=1,
                          drop_cells={"P04": [{"assistance": "c1", "task": "line"}]}, seed=3)
    return write_study(root, spec)


@pytest.fixture(scope="module")
def report(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["analyze", str(study), "--out", str(out)]) == 0
    return out


def test_tables_hold_the_known_effects(report):
    anova = pd.read_csv(report / "anova.csv")
    dur = anova[(anova.measure == "duration_s")].set_index("effect")
    # 8 complete participants (P04 lacks a cell): error df (3-1)(8-1) = 14
    assert dur.loc["assistance", "df2"] == 14 and dur.loc["assistance", "n"] == 8
    assert dur.loc["assistance", "p"] < 1e-3 and dur.loc["task", "p"] < 1e-3
    assert {"assistance within task=line", "assistance within task=semicircle"} <= set(dur.index)
    desc = pd.read_csv(report / "descriptives.csv")
    d = desc[desc.measure == "duration_s"].set_index(["assistance", "task"])
    for (a, t), row in d.iterrows():     # generated cell means, up to noise and person offsets
        assert row["mean"] == pytest.approx(default_means({"assistance": a, "task": t})["duration_s"],
                                            rel=0.2)
        assert row["n"] == 8 and row["trials"] == 16
        assert row["se"] == pytest.approx(row["sd"] / 8**0.5)
    ph = pd.read_csv(report / "posthoc.csv")
    big = ph[(ph.measure == "duration_s") & (ph.family == "assistance") & (ph.method == "tukey_pooled")
             & (ph.level_a == "none") & (ph.level_b == "c3")].iloc[0]
    assert big["diff"] > 0 and big["ci_low"] > 0 and big["p"] < 0.05
    assert set(ph["method"]) == {"tukey_pooled", "paired_t_holm"}
    excl = pd.read_csv(report / "exclusions.csv")
    assert set(excl.participant) == {"P04"} and "assistance=c1, task=line" in excl.missing_cells.iloc[0]


def test_report_is_self_contained_and_says_what_was_done(report):
    page = (report / "report.html").read_text()
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(imgs) == len(list((report / "figures").glob("*.png"))) >= 3
    assert base64.b64decode(imgs[0])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r"""(src|href)=["'](?!data:|#)""", page)   # nothing to fetch
    anchors = re.findall(r"href='#(s\d+)'", page)
    assert len(anchors) >= 5 and all(f"id='{a}'" in page for a in anchors)
    md = (report / "report.md").read_text()
    for text in (page, md):
        assert len(APA.findall(text)) >= 9
        assert "P04 (assistance=c1, task=line)" in text
        assert "9 aborted trials excluded" in text and "18 practice trials excluded" in text
        assert "F(2, 56)" in text and "F(2, 16)" in text           # the paper's df note
        assert "statsmodels" in text and "scipy" in text            # versions
        assert "Mauchly" in text and "Tukey HSD (pooled error)" in text
        assert ("3 x 2 repeated-measures ANOVAs with the within-subject factors assistance "
                "(none, c1, c3) x task (line, semicircle)") in text
    for stem in ("fig_duration_s", "fig_mean_deviation_m", "fig_rating_intelligence"):
        assert (report / "figures" / f"{stem}.png").stat().st_size > 5000
        assert (report / "figures" / f"{stem}.svg").read_text().lstrip().startswith("<?xml")


def test_paired_error_option_is_used_and_named(study, tmp_path):
    assert main(["analyze", str(study), "--out", str(tmp_path), "--posthoc-error", "paired",
                 "--measures", "duration_s", "--no-figures"]) == 0
    ph = pd.read_csv(tmp_path / "posthoc.csv")
    assert set(ph["method"]) == {"tukey_paired", "paired_t_holm"}
    assert set(ph.loc[ph.method == "tukey_paired", "df"]) == {7}
    assert "df = n-1 = 7" in ph.loc[ph.method == "tukey_paired", "error_term"].iloc[0]
    assert "Tukey HSD (paired error)" in (tmp_path / "report.md").read_text()
    assert not (tmp_path / "figures").exists()


def test_too_few_participants_is_a_clear_error(tmp_path, capsys):
    one = write_study(tmp_path / "data", SyntheticStudy(study="one", participants=1, repetitions=1))
    assert main(["analyze", str(one), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "1 participant(s)" in err and "needs at least 2" in err
    assert main(["analyze", str(tmp_path / "nothing"), "--out", str(tmp_path / "out")]) == 2
    assert "no such study folder" in capsys.readouterr().err
    assert main(["analyze", str(one), "--levels", "assistance"]) == 2
    assert "expected FACTOR=LEVEL" in capsys.readouterr().err
    assert main(["analyze", str(one), "--simple-effects", "speed"]) == 2
    err = capsys.readouterr().err
    assert err.count("'speed' is not a factor of this study") == 1
    assert main(["analyze", str(one), "--measures", "duraton_s"]) == 2
    assert "['duraton_s'] not in trials.csv" in capsys.readouterr().err


def test_runs_on_sessions_written_by_the_protocol_engine(tmp_path):
    """Real session machine + stand-in trials: the reader's layout, not our generator's."""
    from study.runner import StandInTrial, run_session
    proto = Path(__file__).resolve().parents[2] / "protocols" / "demo.toml"
    for i in range(3):
        run_session(proto, f"P{i + 1:02d}", tmp_path / "data", StandInTrial(ticks=10, seed=i),
                    seed=i, participant_index=i)
    out = tmp_path / "out"
    assert main(["analyze", str(tmp_path / "data" / "demo"), "--out", str(out)]) == 0
    anova = pd.read_csv(out / "anova.csv")
    assert "mean_deviation_m" in set(anova.measure)
    assert set(anova.loc[anova.kind != "simple", "effect"]) == {"assistance", "task",
                                                               "assistance x task"}
    md = (out / "report.md").read_text()
    # the stand-in trial always lasts the same time: reported, not crashed on
    assert "duration_s: not analysed" in md and "do not vary within participants" in md
    svg = (out / "figures" / "fig_mean_deviation_m.svg").read_text()
    assert all(f">{task}</text>" in svg for task in ("line", "arc", "semicircle"))  # by task


def test_damaged_files_are_reported_and_the_rest_analysed(tmp_path):
    study = write_study(tmp_path / "data", SyntheticStudy(study="torn", participants=4, seed=2))
    trials = study / "P02" / "S1" / "trials.csv"
    data = trials.read_bytes()
    trials.write_bytes(data[:-25])                      # a torn last line, as after a crash
    (study / "P03" / "S1" / "session.json").write_text("{not json")
    out = tmp_path / "out"
    assert main(["analyze", str(study), "--out", str(out), "--no-figures",
                 "--measures", "duration_s"]) == 0
    md = (out / "report.md").read_text()
    assert "last line truncated" in md and "not valid JSON" in md
    anova = pd.read_csv(out / "anova.csv")
    # P03 unreadable; P02 lost only the torn trial, so its last cell misses a repetition
    assert set(anova["n"]) == {3}
    desc = pd.read_csv(out / "descriptives.csv")
    assert desc["trials"].sum() == 3 * 6 * 3 - 1


def test_analyst_exclusions_and_within_error_bars(study, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["analyze", str(study), "--out", str(out), "--exclude", "P01", "P02",
                 "--measures", "duration_s", "--error-bars", "within"]) == 0
    anova = pd.read_csv(out / "anova.csv")
    assert set(anova["n"]) == {6}                      # 9 - P04 (missing cell) - P01 - P02
    md = (out / "report.md").read_text()
    assert "excluded by the analyst: P01, P02" in md and "Cousineau-Morey" in md
    assert "9 completed" in md
    assert main(["analyze", str(study), "--out", str(out), "--exclude", "P99"]) == 2
    assert "['P99'] not in this study" in capsys.readouterr().err
    assert main(["analyze", str(study), "--out", str(out), "--exclude-simulated"]) == 2
    assert "no trials left" in capsys.readouterr().err
