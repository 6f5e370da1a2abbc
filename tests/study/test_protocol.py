"""Protocol files: the shipped studies load as designed; every broken file in
tests/study/broken_protocols gives the error its first line promises."""
from __future__ import annotations

from pathlib import Path

import pytest

from app.cli import main as cli
from study.protocol import ProtocolError, load_protocol, parse_protocol, participants_multiple

ROOT = Path(__file__).resolve().parents[2]
PROTOCOLS = sorted((ROOT / "protocols").glob("*.toml"))
BROKEN = sorted((Path(__file__).parent / "broken_protocols").glob("*.toml"))

BASE = """
version = 1
[study]
name = "t"
[design]
factors = { assistance = ["none", "c1"], task = ["line", "arc"] }
"""


def test_all_shipped_protocols_are_present_and_valid():
    names = {p.name for p in PROTOCOLS}
    assert {"study1_single_constraint.toml", "study2_switching.toml", "demo.toml"} <= names
    for path in PROTOCOLS:
        p = load_protocol(path)
        assert p.conditions and len(p.sha256) == 64


def test_study1_is_the_papers_2x3_design():
    p = load_protocol(ROOT / "protocols/study1_single_constraint.toml")
    assert p.factors == ["assistance", "task"]
    assert [c.id for c in p.conditions] == ["none-line", "none-arc", "none-semicircle",
                                            "c1-line", "c1-arc", "c1-semicircle"]
    by = {c.id: c for c in p.conditions}
    assert by["none-arc"].assistance["confidence"] == "none"
    assert by["c1-semicircle"].assistance["confidence"] == "c1"
    # shared parameters reach every condition
    assert {c.assistance["degree"] for c in p.conditions} == {3}
    assert {c.assistance["kernel"] for c in p.conditions} == {"poly"}
    assert p.model.training.trials >= 1 and p.model.training.task == "practice"
    assert p.model.questionnaire.likert[0].id == "intelligence" and p.model.questionnaire.likert[0].points == 7
    assert p.time_limit("semicircle") == 75.0 and p.time_limit("line") == 60.0


def test_study2_crosses_confidence_and_switching_tasks():
    p = load_protocol(ROOT / "protocols/study2_switching.toml")
    assert sorted((c.factors["confidence"], c.task) for c in p.conditions) == [
        ("c1", "line_to_line"), ("c1", "line_to_sine"), ("c3", "line_to_line"), ("c3", "line_to_sine")]
    assert all(c.assistance["confidence"] == c.factors["confidence"] for c in p.conditions)


def test_demo_is_short():
    demo = load_protocol(ROOT / "protocols/demo.toml")
    study1 = load_protocol(ROOT / "protocols/study1_single_constraint.toml")
    assert demo.model.design.repetitions == 1
    assert demo.model.training.trials <= 1
    assert len(demo.conditions) <= len(study1.conditions)


def test_degradation_factor_sets_only_its_level():
    p = load_protocol(ROOT / "protocols/example_degradation.toml")
    by = {c.id: c for c in p.conditions}
    assert by["full-c1"].degradation == {"latency_ms": 0.0, "rate_hz": 0.0, "quantize_levels": 0}
    assert by["degraded-c1"].degradation == {"latency_ms": 200.0, "rate_hz": 10.0, "quantize_levels": 5}
    assert {c.task for c in p.conditions} == {"arc"}


def test_condition_override_beats_levels_and_shared_table():
    p = parse_protocol(BASE + """
[assistance]
window = 150
[levels.assistance.c1]
assistance = { confidence = "c1", window = 100 }
[conditions.c1-arc]
assistance = { window = 60 }
""", "t.toml")
    by = {c.id: c for c in p.conditions}
    assert by["none-line"].assistance == {"window": 150}
    assert by["c1-line"].assistance == {"window": 100, "confidence": "c1"}
    assert by["c1-arc"].assistance["window"] == 60


def test_only_given_assistance_keys_are_passed_on():
    p = parse_protocol(BASE, "t.toml")
    assert all(c.assistance == {} for c in p.conditions)   # AssistConfig's own defaults apply


def test_task_names_come_from_study_tasks():
    from study.protocol import known_tasks
    from study.tasks import TASKS
    assert set(known_tasks()) == set(TASKS)


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.stem)
def test_broken_protocol_gives_its_expected_error(path):
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: "), f"{path.name}: first line must be '# expect: PATH | TEXT'"
    key, _, text = first[len("# expect: "):].partition(" | ")
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    err = info.value
    assert err.file == str(path)
    matching = [m for p, m in err.errors if p == key.strip() and text.strip() in m]
    assert matching, f"{path.name}: expected an error at {key!r} containing {text!r}, got {err.errors}"
    assert str(path) in str(err)          # the message names the file


def test_corpus_covers_the_issue_categories():
    stems = {p.stem for p in BROKEN}
    for needed in ("unknown_top_key", "wrong_type_repetitions", "unknown_task", "unknown_level",
                   "impossible_williams", "impossible_full_permutation", "syntax_error"):
        assert needed in stems


def test_check_protocol_cli_exit_codes(capsys):
    assert cli(["check-protocol", str(ROOT / "protocols/study1_single_constraint.toml")]) == 0
    out = capsys.readouterr().out
    assert "6 conditions" in out and "balanced for multiples of 6" in out
    bad = BROKEN[0]
    assert cli(["check-protocol", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    # one bad file among good ones still fails, and the good one is still summarised
    assert cli(["check-protocol", str(PROTOCOLS[0]), str(bad)]) == 2


def test_missing_file_is_reported_not_raised(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert cli(["check-protocol", str(missing)]) == 2
    assert "nope.toml: file not found" in capsys.readouterr().err


def test_all_errors_reported_at_once():
    with pytest.raises(ProtocolError) as info:
        parse_protocol(BASE + 'repetitions = "x"\ncounterbalance = "latin"\n', "t.toml")
    keys = {p for p, _ in info.value.errors}
    assert {"design.repetitions", "design.counterbalance"} <= keys


def test_participants_multiple_matches_williams_rule():
    even = parse_protocol(BASE, "t.toml")          # 4 conditions
    assert participants_multiple(even.model) == 4
    odd = parse_protocol(BASE.replace('["none", "c1"]', '["none", "c1", "c3"]'), "t.toml")
    assert participants_multiple(odd.model) == 6   # 6 conditions, even
    three = parse_protocol(BASE.replace('assistance = ["none", "c1"], ', ''
                                        ).replace('"arc"]', '"arc", "semicircle"]'), "t.toml")
    assert participants_multiple(three.model) == 6  # 3 conditions: the pair of squares


def test_assistance_schema_matches_assist_config():
    """study validates assistance tables itself (study must not import assist); this
    catches the two drifting apart."""
    import dataclasses
    import assist
    from study.protocol import Assistance
    assert {f.name for f in dataclasses.fields(assist.AssistConfig)} == set(Assistance.model_fields)
    for path in PROTOCOLS:
        for c in load_protocol(path).conditions:
            assist.AssistConfig.from_dict(c.assistance)       # raises ValueError on a bad table
