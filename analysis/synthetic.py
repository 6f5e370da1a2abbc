"""Synthetic studies with known effects, written in the storage layout.

For tests, benchmarks and trying the report before real data exist. Cell means
are set by the caller (or the defaults below: assistance helps, more on the
harder task); each participant adds a random offset, each trial noise.
Questionnaires are filled on the last repetition of each condition, as a
protocol asks them once per block.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import time
from dataclasses import dataclass, field
from typing import Callable
from pathlib import Path

import numpy as np

TLX = ["tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort",
       "tlx_frustration"]


def default_means(cell: dict[str, str]) -> dict[str, float]:
    """Effects of the paper's kind: assistance shortens time and deviation, more on the semicircle."""
    a = {"none": 0.0, "c1": 1.0, "c3": 1.6}.get(cell.get("assistance", ""), 0.0)
    hard = 1.0 if cell.get("task") in ("semicircle", "arc") else 0.0
    return {
        "duration_s": 20.0 + 6.0 * hard - 2.0 * a - 1.5 * a * hard,
        "mean_deviation_m": 0.020 + 0.010 * hard - 0.004 * a - 0.003 * a * hard,
        "rating_intelligence": 3.0 + 1.0 * a,
        "tlx": 50.0 + 10.0 * hard - 8.0 * a,
    }


@dataclass
class SyntheticStudy:
    study: str = "synthetic"
    participants: int = 12
    factors: dict[str, list[str]] = field(default_factory=lambda: {
        "assistance": ["none", "c1", "c3"], "task": ["line", "semicircle"]})
    repetitions: int = 3
    practice_trials: int = 2
    aborted_per_participant: int = 0       # extra aborted trials (re-run afterwards)
    participant_sd: float = 0.15           # relative to each measure's grand mean
    noise_sd: float = 0.10
    seed: int = 0
    drop_cells: dict[str, list[dict[str, str]]] = field(default_factory=dict)  # participant -> cells
    means: Callable[[dict[str, str]], dict[str, float]] = default_means
    questionnaires: bool = True


def write_study(root: str | Path, spec: SyntheticStudy, ticks: bool = True) -> Path:
    """Write spec under root/<study>/ with the storage writer and return that folder.

    ticks: also write a two-row timeseries per trial, so the reader finds every file.
    """
    from study.storage import SessionStore, trial_columns

    rng = np.random.default_rng(spec.seed)
    study_dir = Path(root) / spec.study
    names = list(spec.factors)
    cells = [dict(zip(names, combo)) for combo in itertools.product(*spec.factors.values())]
    protocol = {"study": {"name": spec.study},
                "design": {"factors": dict(spec.factors), "repetitions": spec.repetitions}}
    sha = hashlib.sha256(json.dumps(protocol, sort_keys=True).encode()).hexdigest()
    columns = trial_columns(names)
    for p_i in range(spec.participants):
        pid = f"P{p_i + 1:02d}"
        store = SessionStore.create(root, spec.study, pid, "S1", columns)
        offset = rng.normal(0, spec.participant_sd)
        order = [cells[j] for j in rng.permutation(len(cells))]
        dropped = spec.drop_cells.get(pid, [])
        rows = []
        t0 = 1.7e9 + p_i * 3600.0

        def add(block, cell, rep, values, aborted=False):
            idx = len([r for r in rows if r["status"] != "aborted"])
            row = {"participant": pid, "session": "S1", "trial_index": idx, "block": block,
                   "condition": "-".join(cell[f] for f in names),
                   **{f: cell[f] for f in names if f != "task"}, "task": cell.get("task", "line"),
                   "repetition": rep, "position": idx, "attempt": 1,
                   "status": "aborted" if aborted else "completed", "simulated": True,
                   "started_at": _iso(t0 + 60 * idx), "ended_at": _iso(t0 + 60 * idx + 30)}
            if aborted:
                row["duration_s"] = 3.0
            else:
                row.update(values)
                if any(r["trial_index"] == idx for r in rows):
                    row["attempt"] = 2
            rows.append(row)
            store.append_trial(columns, row)
            if ticks and not aborted:
                _write_ticks(store, idx, len(spec.factors))

        for r in range(spec.practice_trials):
            cell = {**cells[0], "task": "practice"} if "task" not in names else cells[0]
            add("practice", cell, r, _trial_values(spec.means(cells[0]), offset, spec, rng, False))
        for c_i, cell in enumerate(order):
            if any(all(cell.get(k) == v for k, v in d.items()) for d in dropped):
                continue
            for rep in range(spec.repetitions):
                if c_i == 0 and rep == 0:
                    for _ in range(spec.aborted_per_participant):
                        add("main", cell, rep, {}, aborted=True)
                last = rep == spec.repetitions - 1
                add("main", cell, rep,
                    _trial_values(spec.means(cell), offset, spec, rng, last and spec.questionnaires))
        store.write_session({
            "study": spec.study, "participant": pid, "session": "S1", "protocol": protocol,
            "protocol_sha256": sha, "protocol_path": f"protocols/{spec.study}.toml",
            "factors": names,
            "schedule": [{k: r[k] for k in ("trial_index", "block", "task", *names)}
                         for r in rows if r["status"] != "aborted"],
            "seed": spec.seed, "software_version": "synthetic", "simulated": True,
            "created_at": _iso(t0), "updated_at": _iso(t0 + 60 * len(rows)), "status": "completed",
        })
        store.append_event({"t": t0, "type": "session_started"})
        store.append_event({"t": t0 + 60 * len(rows), "type": "session_completed"})
    return study_dir


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + "Z"


def _write_ticks(store, idx: int, dim: int) -> None:
    w = store.open_ticks(idx)
    for k in range(2):
        z = [0.0] * 2
        w.write({"tick": k, "t_s": k / 30, "u": z, "s": z, "s_user": z, "proj": z, "target": z,
                 "c1": 0.0, "c2": 0.0, "c3": 0.0, "c": 0.0, "deviation_m": 0.0,
                 "input_age_ms": 0.0, "paused": 0})
    w.close(sync=False)


def _trial_values(mu, offset, spec, rng, ask):
    def draw(m):
        return m * (1 + offset + rng.normal(0, spec.noise_sd))
    dur = max(draw(mu["duration_s"]), 0.5)
    dev = max(draw(mu["mean_deviation_m"]), 1e-4)
    out = {"duration_s": round(dur, 4), "mean_deviation_m": round(dev, 6),
           "max_deviation_m": round(dev * 2.5, 6), "goal_reached": True}
    if ask:
        out["rating_intelligence"] = int(np.clip(np.rint(mu["rating_intelligence"] + offset * 3
                                                         + rng.normal(0, 0.8)), 1, 7))
        tlx = [float(np.clip(mu["tlx"] * (1 + offset) + rng.normal(0, 10), 0, 100)) for _ in TLX]
        out.update({k: round(v, 1) for k, v in zip(TLX, tlx)})
        out["tlx_raw"] = round(float(np.mean(tlx)), 2)
    return out


def main(argv: list[str] | None = None) -> int:
    """python -m analysis.synthetic --out data --participants 9: a study to try `analyze` on."""
    import argparse
    p = argparse.ArgumentParser(prog="python -m analysis.synthetic", description=main.__doc__)
    p.add_argument("--out", required=True, help="data folder; the study goes to OUT/<study>")
    p.add_argument("--study", default="synthetic")
    p.add_argument("--participants", type=int, default=12)
    p.add_argument("--repetitions", type=int, default=3)
    p.add_argument("--aborted", type=int, default=0, help="aborted attempts per participant")
    p.add_argument("--drop", nargs="*", default=[], metavar="PID:FACTOR=LEVEL,...",
                   help="cells a participant never did, e.g. P03:assistance=c1,task=line")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    drop: dict[str, list[dict[str, str]]] = {}
    for item in a.drop:
        pid, _, cell = item.partition(":")
        drop.setdefault(pid, []).append(dict(kv.split("=", 1) for kv in cell.split(",") if "=" in kv))
    path = write_study(a.out, SyntheticStudy(study=a.study, participants=a.participants,
                                             repetitions=a.repetitions,
                                             aborted_per_participant=a.aborted, drop_cells=drop,
                                             seed=a.seed))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
