"""Counterbalancing: the balance properties of each scheme, blocked designs, and
the trial list a participant gets."""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from app.cli import main as cli
from study.protocol import parse_protocol, load_protocol
from study.schedule import (balance, block_orders, build_schedule, condition_order, design_balance,
                            order_for, williams)

ROOT = Path(__file__).resolve().parents[2]


def proto(factors: str, extra: str = "", design: str = "") -> object:
    return parse_protocol(f"""
version = 1
[study]
name = "t"
[design]
factors = {{ {factors} }}
{design}
{extra}
""", "t.toml")


@pytest.mark.parametrize("n", range(2, 13))
def test_williams_balances_positions_and_carryover(n):
    rows = williams(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    assert all(sorted(r) == list(range(n)) for r in rows)     # each row is an order
    b = balance([[str(c) for c in r] for r in rows], [str(c) for c in range(n)])
    k = len(rows) // n
    assert (b.position_counts == k).all()                     # each condition k times in each position
    off = b.carryover_counts[~np.eye(n, dtype=bool)]
    # each ordered pair (a before b) exactly once per square: n-1 successors per condition
    assert (off == (1 if n % 2 == 0 else 2)).all()
    assert (np.diag(b.carryover_counts) == 0).all()
    assert b.balanced


def test_williams_single_square_fails_for_odd_n():
    # why the pair of squares is needed: one square of odd order is not carry-over balanced
    rows = williams(5)[:5]
    assert not balance([[str(c) for c in r] for r in rows]).carryover_balanced


def test_balance_detects_unbalanced_orders():
    b = balance([["A", "B", "C"], ["A", "C", "B"]])
    assert not b.positions_balanced and not b.balanced


@pytest.mark.parametrize("n", [2, 3, 4])
def test_full_permutation_gives_every_order_once(n):
    orders = [tuple(order_for("full", n, i, 0)) for i in range(math.factorial(n))]
    assert sorted(orders) == sorted(itertools.permutations(range(n)))
    assert order_for("full", n, math.factorial(n), 0) == list(orders[0])   # wraps around


def test_random_is_seeded_and_depends_on_participant():
    a = [order_for("random", 6, i, 7) for i in range(20)]
    assert a == [order_for("random", 6, i, 7) for i in range(20)]
    assert len({tuple(o) for o in a}) > 5
    assert a != [order_for("random", 6, i, 8) for i in range(20)]


def test_fixed_keeps_protocol_order():
    assert order_for("fixed", 4, 9, 0) == [0, 1, 2, 3]


def test_bad_index_or_scheme():
    with pytest.raises(ValueError, match="participant index"):
        order_for("williams", 3, -1, 0)
    with pytest.raises(ValueError, match="scheme"):
        order_for("latin", 3, 0, 0)


@pytest.mark.parametrize("n_a,n_b", [(2, 1), (2, 2), (3, 1), (2, 3), (3, 3), (2, 5), (4, 3)])
def test_protocol_orders_balanced_over_one_cycle(n_a, n_b):
    levels_a = ", ".join(f'"a{i}"' for i in range(n_a))
    levels_b = ", ".join(f'"b{i}"' for i in range(n_b))
    p = proto(f"a = [{levels_a}], b = [{levels_b}]", design='task = "line"')
    n = n_a * n_b
    cycle = n if n % 2 == 0 else 2 * n
    b = design_balance(p, 2 * cycle)["conditions"]
    assert b.balanced and (b.position_counts == 2 * cycle // n).all()


@pytest.mark.parametrize("within,blocks", [(2, 2), (2, 3), (3, 2), (4, 2)])
def test_blocked_design_balances_blocks_and_within(within, blocks):
    lw = ", ".join(f'"w{i}"' for i in range(within))
    lb = ", ".join(f'"b{i}"' for i in range(blocks))
    p = proto(f"blk = [{lb}], w = [{lw}]", design='task = "line"\nblock_by = ["blk"]')
    need = (blocks if blocks % 2 == 0 else 2 * blocks) * (within if within % 2 == 0 else 2 * within)
    bal = design_balance(p, need)
    assert set(bal) == {"blocks"} | {f"within b{i}" for i in range(blocks)}
    assert all(b.balanced for b in bal.values()), {k: (v.position_counts, v.carryover_counts) for k, v in bal.items()}
    for i in range(need):                     # the block factor never changes inside a block
        for blk in block_orders(p, i):
            assert len({c.split("-")[0] for c in blk}) == 1 and len(blk) == within


def test_schedule_is_deterministic_and_complete():
    p = load_protocol(ROOT / "protocols/study1_single_constraint.toml")
    a, b = build_schedule(p, 5), build_schedule(p, 5)
    assert a == b
    assert build_schedule(p, 5) != build_schedule(p, 4)
    main = [s for s in a if s.block == "main"]
    reps = p.model.design.repetitions
    assert len(main) == len(p.conditions) * reps
    for c in p.conditions:
        mine = [s for s in main if s.condition == c.id]
        assert sorted(s.repetition for s in mine) == list(range(1, reps + 1))
        assert mine[0].task == c.task and mine[0].assistance == c.assistance
    assert [s.trial_index for s in a] == list(range(len(a)))
    practice = [s for s in a if s.block == "practice"]
    assert len(practice) == p.model.training.trials
    assert all(s.task == "practice" and s.questionnaire == [] and s.position == 0 for s in practice)
    assert all(s.assistance == {"confidence": "none"} for s in practice)
    # consecutive repetitions: position counts up by condition
    assert [s.position for s in main] == [i // reps + 1 for i in range(len(main))]
    assert condition_order(p, 5) == [s.condition for s in main][::reps]


def test_breaks_every_n_and_between_blocks():
    p = load_protocol(ROOT / "protocols/study1_single_constraint.toml")   # every = 6
    main = [s for s in build_schedule(p, 0) if s.block == "main"]
    assert [i for i, s in enumerate(main) if s.break_after] == [5]          # not after the last trial
    q = load_protocol(ROOT / "protocols/example_degradation.toml")        # between blocks only
    main = [s for s in build_schedule(q, 0) if s.block == "main"]
    brk = [i for i, s in enumerate(main) if s.break_after]
    assert brk == [3] and main[3].block_index == 1 and main[4].block_index == 2


def test_questionnaire_after_last_repetition_only():
    q = load_protocol(ROOT / "protocols/example_degradation.toml")
    main = [s for s in build_schedule(q, 0) if s.block == "main"]
    asked = [s for s in main if s.questionnaire]
    assert all(s.repetition == q.model.design.repetitions for s in asked)
    assert len(asked) == len(q.conditions)
    kinds = [it["kind"] for it in asked[0].questionnaire]
    assert kinds == ["likert", "nasa_tlx"]
    assert [s["column"] for s in asked[0].questionnaire[1]["scales"]] == [
        "tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort", "tlx_frustration"]


def test_cycle_repetition_order():
    p = proto('task = ["line", "arc"]', design="repetitions = 2\nrepetition_order = \"cycle\"")
    main = [s for s in build_schedule(p, 0) if s.block == "main"]
    assert [s.condition for s in main] == ["line", "arc", "line", "arc"]
    assert [s.repetition for s in main] == [1, 1, 2, 2]


def test_trialspec_round_trips_through_json():
    import json
    from study.schedule import TrialSpec
    p = load_protocol(ROOT / "protocols/example_degradation.toml")
    for s in build_schedule(p, 3):
        assert TrialSpec.from_dict(json.loads(json.dumps(s.to_dict()))) == s


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.integers(1, 3), min_size=1, max_size=3), reps=st.integers(1, 3),
       scheme=st.sampled_from(["williams", "full", "random", "fixed"]), idx=st.integers(0, 50))
def test_every_schedule_runs_each_condition_reps_times(sizes, reps, scheme, idx):
    if math.prod(sizes) > 8 and scheme == "full":
        scheme = "williams"
    factors = ", ".join(f"f{i} = [" + ", ".join(f'"l{j}"' for j in range(n)) + "]" for i, n in enumerate(sizes))
    p = proto(factors, design=f'task = "line"\nrepetitions = {reps}\ncounterbalance = "{scheme}"')
    main = [s for s in build_schedule(p, idx) if s.block == "main"]
    counts = {c.id: 0 for c in p.conditions}
    for s in main:
        counts[s.condition] += 1
    assert set(counts.values()) == {reps}


def test_schedule_cli_prints_balanced_study1(capsys, tmp_path):
    out_json = tmp_path / "s.json"
    rc = cli(["schedule", str(ROOT / "protocols/study1_single_constraint.toml"), "--participants", "12",
              "--json", str(out_json)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "balanced for 12 participants" in out
    assert "each condition 2x in every position" in out and "each ordered pair 2x" in out
    import json
    doc = json.loads(out_json.read_text())
    assert len(doc["orders"]) == 12 and doc["balance"]["conditions"]["carryover_balanced"] is True


def test_schedule_cli_warns_for_incomplete_cycle(capsys):
    rc = cli(["schedule", str(ROOT / "protocols/study1_single_constraint.toml"), "--participants", "5"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "NOT balanced" in out and "multiples of 6" in out


def test_schedule_cli_bad_protocol_exits_2(capsys):
    bad = Path(__file__).parent / "broken_protocols" / "unknown_task.toml"
    assert cli(["schedule", str(bad)]) == 2
    assert "unknown task 'circle'" in capsys.readouterr().err


def test_schedule_cli_run_sheet(tmp_path, capsys):
    import csv
    sheet = tmp_path / "sheet.csv"
    p = load_protocol(ROOT / "protocols/study1_single_constraint.toml")
    assert cli(["schedule", str(ROOT / "protocols/study1_single_constraint.toml"), "-n", "3",
                "--csv", str(sheet)]) == 0
    rows = list(csv.DictReader(open(sheet, newline="")))
    assert len(rows) == 3 * len(build_schedule(p, 0))
    mine = [r for r in rows if r["participant_index"] == "2"]
    assert [r["condition"] for r in mine] == [s.condition for s in build_schedule(p, 2)]
    assert list(rows[0])[:7] == ["participant_index", "trial_index", "block", "block_index", "condition",
                                 "assistance", "task"]


def test_overlays_can_be_a_factor():
    p = proto('feedback = ["plain", "shown"], task = ["line"]',
              extra='[display]\noverlays = ["timer"]\n[levels.feedback.shown]\noverlays = ["confidence"]')
    by = {s.condition: s.overlays for s in build_schedule(p, 0)}
    assert by == {"practice": ["timer"], "plain-line": ["timer"], "shown-line": ["timer", "confidence"]}
