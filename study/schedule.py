"""Counterbalanced schedules: condition orders and the per-trial `TrialSpec`s.

Schemes: "williams" (balanced Latin square; for odd n the pair of squares),
"full" (all n! orders), "random" (seeded shuffle) and "fixed" (protocol order).
Participant p gets row p mod (number of rows), so a schedule is a pure function
of (protocol, participant index). Blocked designs order the blocks with
`design.block_order` and the conditions within each block with
`design.counterbalance`.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from study.protocol import TLX_SCALES, Protocol, condition_id, sequences_needed, task_time_limit


@dataclass(frozen=True)
class TrialSpec:
    trial_index: int             # 0-based, session order; names timeseries/trial_NNN.csv
    block: str                   # "practice" | "main"
    condition: str               # condition id, "practice" for training trials
    factors: dict[str, str | None]
    task: str
    repetition: int              # 1-based repetition of this condition (practice: 1..n)
    position: int                # 1-based position of the condition in the order (practice: 0)
    assistance: dict[str, Any]   # for assist.AssistConfig.from_dict
    degradation: dict[str, Any]  # latency_ms, rate_hz, quantize_levels (0 = off)
    time_limit_s: float
    questionnaire: list[dict[str, Any]]
    break_after: bool
    block_index: int = 0         # 0 for practice, 1.. for the main blocks (1 if unblocked)
    instructions: str = ""
    control: dict[str, float] = field(default_factory=dict)   # v_max, deadzone, sensitivity
    overlays: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrialSpec":
        return cls(**d)


# ---------------------------------------------------------------- orders
def williams(n: int) -> list[list[int]]:
    """Williams design: n rows for even n, 2n rows (square + mirror) for odd n."""
    if n < 1:
        raise ValueError(f"n: at least 1 condition expected, got {n}")
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [row[::-1] for row in rows]
    return rows


def order_for(scheme: str, n: int, index: int, seed: int, salt: int = 0) -> list[int]:
    """The order of n items for one participant (or block) index."""
    if index < 0:
        raise ValueError(f"participant index: a non-negative integer expected, got {index}")
    if scheme == "williams":
        rows = williams(n)
        return rows[index % len(rows)]
    if scheme == "full":
        k = index % math.factorial(n)
        return list(_nth_permutation(n, k))
    if scheme == "random":
        rng = np.random.default_rng([seed, index, salt])
        return [int(i) for i in rng.permutation(n)]
    if scheme == "fixed":
        return list(range(n))
    raise ValueError(f"scheme: one of williams, full, random, fixed expected, got {scheme!r}")


def _nth_permutation(n: int, k: int) -> tuple[int, ...]:
    items, out = list(range(n)), []
    for i in range(n, 0, -1):
        f = math.factorial(i - 1)
        out.append(items.pop(k // f))
        k %= f
    return tuple(out)


# ---------------------------------------------------------------- schedule
def _cells(protocol: Protocol, factors: list[str]) -> list[dict[str, str]]:
    levels = protocol.model.design.factors
    return [dict(zip(factors, c)) for c in itertools.product(*(levels[f] for f in factors))]


def block_orders(protocol: Protocol, participant: int) -> list[list[str]]:
    """Condition ids per main block, in the order this participant runs them."""
    d = protocol.model.design
    names = protocol.factors
    within = _cells(protocol, protocol.within_factors)
    blocks = _cells(protocol, list(d.block_by)) if d.block_by else [{}]
    b_order = order_for(d.block_order, len(blocks), participant, d.seed, salt=1) if d.block_by else [0]
    n_b = sequences_needed(d.block_order, len(blocks)) or 1 if d.block_by else 1
    out = []
    for k, b in enumerate(b_order):
        # shift the within-block row by block position: each participant sees the
        # within orders in rotation, and over n_b participants every pairing occurs
        idx = participant // n_b + k if d.block_by else participant
        w_order = order_for(d.counterbalance, len(within), idx, d.seed, salt=2 + k)
        ids = []
        for w in w_order:
            levels = {**blocks[b], **within[w]}
            ids.append(condition_id([levels[f] for f in names]))
        out.append(ids)
    return out


def condition_order(protocol: Protocol, participant: int) -> list[str]:
    return [c for block in block_orders(protocol, participant) for c in block]


def build_schedule(protocol: Protocol, participant: int) -> list[TrialSpec]:
    """Every trial of one participant's session: training first, then the main blocks."""
    m = protocol.model
    control = m.control.model_dump()
    overlays = list(m.display.overlays)
    specs: list[TrialSpec] = []
    tr = m.training
    for i in range(tr.trials):
        specs.append(TrialSpec(
            trial_index=len(specs), block="practice", condition="practice",
            factors={f: None for f in protocol.factors}, task=tr.task, repetition=i + 1, position=0,
            assistance=tr.assistance.model_dump(exclude_none=True),
            degradation={"latency_ms": 0.0, "rate_hz": 0.0, "quantize_levels": 0,
                         **tr.degradation.model_dump(exclude_none=True)},
            time_limit_s=float(tr.time_limit_s or task_time_limit(tr.task)), questionnaire=[], break_after=False, block_index=0,
            instructions=tr.instructions if i == 0 else "", control=control, overlays=overlays))
    reps, ask = m.design.repetitions, m.questionnaire.ask
    blocks = block_orders(protocol, participant)
    main: list[tuple[int, str, int, int]] = []     # (block, condition, repetition, position)
    pos = 0
    for b, ids in enumerate(blocks, start=1):
        positions = {}
        for cid in ids:
            pos += 1
            positions[cid] = pos
        if m.design.repetition_order == "consecutive":
            seq = [(cid, r) for cid in ids for r in range(1, reps + 1)]
        else:
            seq = [(cid, r) for r in range(1, reps + 1) for cid in ids]
        main += [(b, cid, r, positions[cid]) for cid, r in seq]
    total = len(main)
    every = m.breaks.every
    for j, (b, cid, rep, pos) in enumerate(main):
        cond = protocol.condition(cid)
        last = j == total - 1
        brk = not last and ((every > 0 and (j + 1) % every == 0)
                            or (m.breaks.between_blocks and len(blocks) > 1 and main[j + 1][0] != b))
        asked = ask == "every_trial" or rep == reps
        text = m.instructions.trial.format(n=j + 1, total=total, task=cond.task, condition=cid)
        if j == 0 and m.instructions.main:
            text = m.instructions.main + "\n" + text
        if cond.instructions:
            text += "\n" + cond.instructions
        specs.append(TrialSpec(
            trial_index=len(specs), block="main", condition=cid, factors=dict(cond.factors), task=cond.task,
            repetition=rep, position=pos, assistance=dict(cond.assistance), degradation=dict(cond.degradation),
            time_limit_s=protocol.time_limit(cond.task), questionnaire=questionnaire_items(protocol) if asked else [],
            break_after=brk, block_index=b, instructions=text, control=control, overlays=list(cond.overlays)))
    return specs


def questionnaire_items(protocol: Protocol) -> list[dict[str, Any]]:
    q = protocol.model.questionnaire
    items: list[dict[str, Any]] = [
        {"kind": "likert", "id": it.id, "column": f"rating_{it.id}", "prompt": it.prompt,
         "points": it.points, "low": it.low, "high": it.high} for it in q.likert]
    if q.nasa_tlx:
        items.append({"kind": "nasa_tlx", "id": "nasa_tlx", "scales": [
            {"id": s, "column": f"tlx_{s}", "prompt": p, "low": lo, "high": hi, "min": 0, "max": 100}
            for s, p, lo, hi in TLX_SCALES]})
    return items


# ---------------------------------------------------------------- balance
@dataclass
class Balance:
    conditions: list[str]
    position_counts: np.ndarray      # [condition, position]
    carryover_counts: np.ndarray     # [predecessor, successor]
    participants: int

    @property
    def positions_balanced(self) -> bool:
        return bool(self.position_counts.min() == self.position_counts.max())

    @property
    def carryover_balanced(self) -> bool:
        n = len(self.conditions)
        if n < 2:
            return True
        off = self.carryover_counts[~np.eye(n, dtype=bool)]
        return bool(off.min() == off.max() and np.all(np.diag(self.carryover_counts) == 0))

    @property
    def balanced(self) -> bool:
        return self.positions_balanced and self.carryover_balanced


def balance(orders: list[list[str]], conditions: list[str] | None = None) -> Balance:
    """Position and first-order carry-over counts of a set of orders (one per participant)."""
    conditions = list(conditions or sorted({c for o in orders for c in o}))
    idx = {c: i for i, c in enumerate(conditions)}
    n = len(conditions)
    pos = np.zeros((n, max((len(o) for o in orders), default=0)), dtype=int)
    carry = np.zeros((n, n), dtype=int)
    for o in orders:
        for p, c in enumerate(o):
            pos[idx[c], p] += 1
        for a, b in zip(o, o[1:]):
            carry[idx[a], idx[b]] += 1
    return Balance(conditions, pos, carry, len(orders))


def design_balance(protocol: Protocol, participants: int) -> dict[str, Balance]:
    """Balance of the design over participants 0..N-1: the whole order if unblocked;
    the block order and the order within each block if blocked."""
    d = protocol.model.design
    per = [block_orders(protocol, p) for p in range(participants)]
    if not d.block_by:
        return {"conditions": balance([sum(b, []) for b in per], [c.id for c in protocol.conditions])}
    out = {}
    block_names = [condition_id([lv[f] for f in d.block_by]) for lv in _cells(protocol, list(d.block_by))]
    names = protocol.factors
    bpos = [names.index(f) for f in d.block_by]
    wpos = [names.index(f) for f in protocol.within_factors]

    def part(cid: str, where: list[int]) -> str:
        lv = cid.split("-")
        return "-".join(lv[i] for i in where)
    out["blocks"] = balance([[part(b[0], bpos) for b in blocks] for blocks in per], block_names)
    within = [condition_id([lv[f] for f in protocol.within_factors]) for lv in _cells(protocol, protocol.within_factors)]
    for name in block_names:
        orders = [[part(c, wpos) for c in b] for blocks in per for b in blocks if part(b[0], bpos) == name]
        out[f"within {name}"] = balance(orders, within)
    return out
