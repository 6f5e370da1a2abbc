"""Named variants: presets of the knobs the closed-loop check (DESIGN.md) asks for.

A variant fills in every AssistConfig field left as None; keys given explicitly win.
"paper" is eq. 13-21 taken literally. The others add one remedy each on top of it, and
"remedies" combines them; their values are starting points for closed-loop tuning.
"""
from __future__ import annotations

VARIANTS: dict[str, dict] = {
    # eq. 13-21 literally: c free to reach 1, full correction, one window entry per tick
    "paper": dict(max_confidence=1.0, normal_only=False, spacing_m=0.0, components=3),
    # confidence capped so the operator keeps authority once d_t -> 0
    "capped": dict(max_confidence=0.5, normal_only=False, spacing_m=0.0, components=3),
    # correct only across the motion direction: progress along the path stays the operator's
    "normal": dict(max_confidence=1.0, normal_only=True, spacing_m=0.0, components=3),
    # window spaced by distance travelled: a stall does not collapse it, horizon in metres
    "spaced": dict(max_confidence=1.0, normal_only=False, spacing_m=0.004, components=3),
    # number of components chosen each tick (see preimage.choose_components)
    "auto_d": dict(max_confidence=1.0, normal_only=False, spacing_m=0.0, components="auto"),
    # all of the above together
    "remedies": dict(max_confidence=0.5, normal_only=True, spacing_m=0.004, components="auto"),
    # the least harmful in closed loop (docs/piloting.md): a small cap, normal-only, automatic D;
    # use with a short window (window = 40 at 60 Hz, about 0.7 s). It does not lower deviation
    # against no assistance either: no inferred variant did with the simulated operator.
    "gentle": dict(max_confidence=0.2, normal_only=True, spacing_m=0.0, components="auto"),
}

DESCRIPTIONS: dict[str, str] = {
    "paper": "eq. 13-21 literally (c in [0, 1], full correction, window by tick, D = 3)",
    "capped": "confidence capped at 0.5",
    "normal": "only the correction normal to the recent motion direction is applied",
    "spaced": "a state enters the window only after moving 4 mm from the last entry "
              "(window x spacing must be shorter than the path: 150 x 4 mm never fills on 0.4 m)",
    "auto_d": "number of components D chosen automatically every tick",
    "remedies": "cap 0.5 + normal-only + 4 mm spacing + automatic D",
    "gentle": "cap 0.2 + normal-only + automatic D (least harmful in closed loop; use window = 40)",
}
