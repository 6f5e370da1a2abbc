"""analysis.switch_plot: the switch time and the traces come from the data files."""
import numpy as np
import pandas as pd
import pytest

from analysis.switch_plot import main, switch_summary, switch_time, switch_traces
from study.tasks import get_task

PROTOCOL = """
version = 1
[study]
name = "switch_tiny"
[design]
factors = { confidence = ["c1", "c3"] }
task = "line_to_line"
repetitions = 1
counterbalance = "fixed"
[assistance]
variant = "paper"
window = 30
max_confidence = 0.3
normal_only = true
[levels.confidence.c1]
assistance = { confidence = "c1" }
[levels.confidence.c3]
assistance = { confidence = "c3" }
[timing]
time_limit_s = 9
[questionnaire]
nasa_tlx = false
[training]
trials = 0
"""


def test_switch_time_is_first_tick_past_the_first_piece():
    task = get_task("line_to_line")
    frac = task.breaks[1] / task.length
    ticks = pd.DataFrame({"t_s": np.arange(10) * 0.5,
                          "progress": np.r_[np.linspace(0, frac - 0.01, 6), frac, frac + 0.1, 0.9, 1.0]})
    assert switch_time(ticks, "line_to_line") == pytest.approx(3.0)
    ticks["progress"] = 0.1
    assert np.isnan(switch_time(ticks, "line_to_line"))


def test_traces_of_a_simulated_session(tmp_path):
    from app.pilot import SimulatedParticipant
    from study.runner import run_session

    proto = tmp_path / "p.toml"
    proto.write_text(PROTOCOL)
    person = SimulatedParticipant(0, seed=5)
    run_session(proto, "P01", tmp_path / "data", person.trial_fn, simulated=True, seed=5,
                answer_fn=person.answer_fn, participant_index=0)
    res = switch_traces(tmp_path / "data", tasks=("line_to_line",))
    assert res["participant"] == "P01"
    levels = res["traces"]["line_to_line"]
    assert set(levels) == {"c1", "c3"}
    for t_rel, c, dev in levels.values():
        assert len(t_rel) == len(c) == len(dev) > 100
        assert t_rel[0] < 0 < t_rel[-1]                       # the arm passed the corner
        assert np.all((0 <= c) & (c <= 1))
    out = tmp_path / "switch.png"
    assert main([str(tmp_path / "data"), "--out", str(out)]) == 0      # plots the tasks present
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = switch_summary(tmp_path / "data", tasks=("line_to_line",))
    assert [(r["confidence"], r["trials"]) for r in summary] == [("c1", 1), ("c3", 1)]
    t_rel, c, _ = levels["c3"]
    after = c[(t_rel >= 0) & (t_rel < 2)]
    assert summary[1]["c_after"] == pytest.approx(after.mean())
    with pytest.raises(ValueError, match="no main trials of participant 'P09'"):
        switch_traces(tmp_path / "data", participant="P09")
