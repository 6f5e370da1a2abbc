"""AssistConfig: every setting of the method in one frozen dataclass."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

from .kernels import KERNELS
from .kpca import ROUTES
from .variants import VARIANTS

CONFIDENCES = ("none", "c1", "c3", "fixed")


@dataclass(frozen=True)
class AssistConfig:
    """Settings of the assistant. Fields left as None are filled in by the variant.

    Distances (spacing_m, min_scale, min_motion) are in the state's units (metres for
    the study tasks); gamma and coef0 act on the normalised window, so they do not.
    """

    kernel: str = "poly"                 # "poly" | "rbf"
    degree: int = 3                      # polynomial degree (Fig. 3a: 3 is the most robust)
    gamma: float = 1.0                   # kernel scale, on normalised states
    coef0: float = 1.0                   # polynomial offset (>= 0 allows the explicit route)
    window: int = 150                    # M, states in the moving window
    components: int | str | None = None  # D, an int >= 1 or "auto"
    ridge: float = 1e-3                  # lambda of the pre-image ridge regression
    gamma1: float = 1.0                  # c1 = exp(-gamma1 d_t), d_t summed over the window
    gamma2: float = 1.0                  # c2 = exp(-gamma2 theta), theta in radians
    confidence: str = "c1"               # "none" | "c1" | "c3" | "fixed"
    fixed_confidence: float = 0.0        # the constant c when confidence == "fixed"
    variant: str = "paper"               # preset for the fields below (assist/variants.py)
    max_confidence: float | None = None  # cap on the confidence used
    normal_only: bool | None = None      # apply only the correction normal to the motion
    spacing_m: float | None = None       # min distance between window entries (0: every tick)
    max_components: int = 6              # upper bound of the automatic D
    auto_smooth: int = 9                 # moving-average length of the automatic-D reference
    route: str = "auto"                  # KPCA route: auto | exact | gram | explicit
    normalize: bool = True               # centre and scale the window before the kernel
    renorm_tol: float = 0.25             # refresh normalisation when drift > tol * scale
    min_scale: float = 1e-3              # window RMS radius below which there is no assistance
    min_motion: float = 1e-6             # |delta_s| or |delta_u| below which theta is undefined

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {sorted(VARIANTS)}, got {self.variant!r}")
        for key, value in VARIANTS[self.variant].items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        self._validate()

    def _validate(self) -> None:
        def bad(name, expected):
            raise ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")

        def number(name, lo=None, hi=None, lo_open=False):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                bad(name, "a finite number")
            if lo is not None and (v < lo or (lo_open and v == lo)):
                bad(name, f"a number {'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi is not None else ""))
            if hi is not None and v > hi:
                bad(name, f"a number <= {hi}")

        def integer(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                bad(name, f"an integer >= {lo}")

        if self.kernel not in KERNELS:
            bad("kernel", f"one of {KERNELS}")
        integer("degree", 1)
        number("gamma", 0, lo_open=True)
        number("coef0")
        integer("window", 3)
        if self.components != "auto":
            integer("components", 1)
            if self.components >= self.window:
                bad("components", f"fewer than window = {self.window}")
        number("ridge", 0)
        number("gamma1", 0)
        number("gamma2", 0)
        if self.confidence not in CONFIDENCES:
            bad("confidence", f"one of {CONFIDENCES}")
        number("fixed_confidence", 0, 1)
        number("max_confidence", 0, 1)
        if not isinstance(self.normal_only, bool):
            bad("normal_only", "true or false")
        number("spacing_m", 0)
        integer("max_components", 1)
        integer("auto_smooth", 1)
        if self.route not in ROUTES:
            bad("route", f"one of {ROUTES}")
        if self.route == "explicit" and not (self.kernel == "poly" and self.coef0 >= 0):
            bad("route", "'auto', 'exact' or 'gram' unless kernel = 'poly' with coef0 >= 0")
        if not isinstance(self.normalize, bool):
            bad("normalize", "true or false")
        number("renorm_tol", 0, lo_open=True)
        number("min_scale", 0)
        number("min_motion", 0)

    @property
    def n_track(self) -> int:
        """Components the KPCA keeps (the fixed D, or the bound of the automatic D)."""
        return self.max_components if self.components == "auto" else int(self.components)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AssistConfig":
        """Build from a protocol's [conditions.*.assistance] table (unknown keys are errors)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"assistance: expected a table of settings, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"assistance: unknown key(s) {unknown}; known keys are {sorted(names)}")
        kw = dict(d)
        # TOML has no int/float distinction problems except ints where floats are meant
        for f in fields(cls):
            if f.name in kw and f.type in ("float", "float | None") and isinstance(kw[f.name], int) \
                    and not isinstance(kw[f.name], bool):
                kw[f.name] = float(kw[f.name])
        try:
            return cls(**kw)
        except TypeError as exc:  # pragma: no cover - names are checked above
            raise ValueError(f"assistance: {exc}") from None

    def to_dict(self) -> dict:
        """Every field, resolved (variant presets filled in); from_dict(to_dict()) == self."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "AssistConfig":
        """Copy with changes; changing the variant re-applies its presets to the fields not given."""
        if "variant" in changes:
            for key in VARIANTS[self.variant]:
                changes.setdefault(key, None)
        return dataclasses.replace(self, **changes)
