"""A simple, documented model of a simulated participant's questionnaire answers.

Used by `constraint-study simulate` so that a simulated study has ratings to analyse.
It is a modelling assumption, not a finding: change it when you have pilot data.

Inputs per trial: mean deviation (mm), duration relative to the time limit, whether the
goal was reached, and the *felt assistance* f in [0, 1] (the mean share of the
commanded step the robot changed, |s_R - s_user| / |s_user - s|, from the tick records).

The participant's accuracy judgement a = clip((ref_mm - dev_mm) / ref_mm, -2, 1)
(1 = on the path, 0 = at the reference deviation, negative = worse).

- Likert "intelligence" (1..points): centre + leniency + 1.0 a + 1.5 f a
  - 1.0 (duration / limit) - 1.0 (goal missed) + N(0, 0.6), rounded and clipped.
  A robot that visibly acts (f) *and* the trial goes well is rated intelligent; one
  that acts while the trial goes badly is rated unintelligent (it fights the person).
- NASA-TLX (0..100, steps of 5): mental, effort and frustration rise as accuracy
  falls and with "fighting" f * max(0, -a); temporal and physical rise with duration;
  performance (0 = perfect, 100 = failure) rises as accuracy falls and if the goal
  was missed; each with N(0, 8) noise and the participant's leniency.

`Rater(seed)` is one person (its leniency is drawn from the seed); `answers(spec,
summary, felt, rng)` fills the trial's questionnaire columns.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REF_DEVIATION_MM = 5.0     # a trial this far off the path, on average, rates as middling


def felt_assistance(records: list[dict], dim: int) -> float:
    """Mean share of the commanded step the robot changed, over the moving ticks, in [0, 1]."""
    shares = []
    for r in records:
        if r.get("paused"):
            continue
        try:
            s = np.array([r[f"s_{i}"] for i in range(dim)], float)
            su = np.array([r[f"s_user_{i}"] for i in range(dim)], float)
            tg = np.array([r[f"target_{i}"] for i in range(dim)], float)
        except KeyError:
            continue
        step = np.linalg.norm(su - s)
        if not np.isfinite(step) or step < 1e-9:
            continue
        change = np.linalg.norm(tg - su)
        if np.isfinite(change):
            shares.append(min(change / step, 1.0))
    return float(np.mean(shares)) if shares else 0.0


def accuracy(mean_deviation_m: float | None) -> float:
    if mean_deviation_m is None or not np.isfinite(mean_deviation_m):
        return -2.0
    dev_mm = 1000.0 * float(mean_deviation_m)
    return float(np.clip((REF_DEVIATION_MM - dev_mm) / REF_DEVIATION_MM, -2.0, 1.0))


@dataclass(frozen=True)
class Rater:
    """One simulated person's answering style."""
    leniency: float = 0.0        # Likert points added to every rating
    tlx_leniency: float = 0.0    # TLX points added to every workload scale

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Rater":
        return cls(leniency=float(rng.normal(0, 0.5)), tlx_leniency=float(rng.normal(0, 6)))

    def answers(self, spec, summary: dict, felt: float, rng: np.random.Generator) -> dict:
        a = accuracy(summary.get("mean_deviation_m"))
        limit = float(getattr(spec, "time_limit_s", 0) or 0)
        rel_time = float(summary.get("duration_s", 0.0)) / limit if limit > 0 else 0.0
        missed = 0.0 if summary.get("goal_reached") else 1.0
        felt = float(np.clip(felt, 0.0, 1.0))
        fight = felt * max(0.0, -a)
        out: dict = {}
        for item in spec.questionnaire:
            if item["kind"] == "likert":
                top = int(item["points"])
                centre = (1 + top) / 2
                z = (centre + self.leniency + 1.0 * a + 1.5 * felt * a - 1.0 * rel_time - 1.0 * missed
                     + rng.normal(0, 0.6))
                out[item["column"]] = int(np.clip(round(z), 1, top))
            else:
                base = {"mental": 40 - 20 * a + 30 * fight, "effort": 45 - 20 * a + 30 * fight,
                        "frustration": 25 - 25 * a + 40 * fight, "temporal": 30 + 30 * rel_time,
                        "physical": 20 + 30 * rel_time, "performance": 30 - 25 * a + 30 * missed}
                for s in item["scales"]:
                    name = s["column"].removeprefix("tlx_")
                    v = base.get(name, 40.0) + self.tlx_leniency + rng.normal(0, 8)
                    lo, hi = float(s.get("min", 0)), float(s.get("max", 100))
                    out[s["column"]] = float(np.clip(5 * round(v / 5), lo, hi))
        return out
