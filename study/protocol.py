"""Protocol files: a study defined by a TOML file, validated with pydantic.

`load_protocol(path)` returns a `Protocol` with the design expanded into its
conditions (the crossing of the factors, each with its task, assistance and
input degradation). Every problem is reported as `file: key.path: message`,
all at once, in a `ProtocolError`. The file reference is docs/protocols.md.
"""
from __future__ import annotations

import hashlib
import itertools
import math
import re
import string
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from study.tasks import TASKS, get_task

Overlay = Literal["trail", "projection", "inferred_constraint", "confidence", "deviation", "timer"]
# trials.csv columns a factor may not be named after ("task" is allowed: see below)
RESERVED_COLUMNS = ("participant", "session", "trial_index", "block", "condition", "repetition",
                    "position", "attempt", "status", "duration_s", "mean_deviation_m",
                    "max_deviation_m", "goal_reached", "simulated", "started_at", "ended_at")
MAX_FULL_PERMUTATION = 8          # 8! = 40320 orders; beyond that nobody can run them all
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,31}$")      # factors, levels, item ids
STUDY_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
TLX_SCALES = (
    ("mental", "Mental demand: how mentally demanding was the task?", "Very low", "Very high"),
    ("physical", "Physical demand: how physically demanding was the task?", "Very low", "Very high"),
    ("temporal", "Temporal demand: how hurried or rushed was the pace of the task?", "Very low", "Very high"),
    ("performance", "Performance: how successful were you in accomplishing what you were asked to do?",
     "Perfect", "Failure"),
    ("effort", "Effort: how hard did you have to work to accomplish your level of performance?",
     "Very low", "Very high"),
    ("frustration", "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
     "Very low", "Very high"),
)


def known_tasks() -> tuple[str, ...]:
    return tuple(TASKS)


def task_time_limit(task: str) -> float:
    return float(get_task(task).time_limit_s)


class ProtocolError(ValueError):
    """All problems of one protocol file; `.errors` is a list of (key path, message)."""

    def __init__(self, file: str, errors: list[tuple[str, str]]):
        self.file = file
        self.errors = errors
        super().__init__("\n".join(f"{file}: {p}: {m}" if p else f"{file}: {m}" for p, m in errors))


# ---------------------------------------------------------------- schema
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


Prob = Annotated[float, Field(ge=0.0, le=1.0)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class Assistance(_Strict):
    """Keys of assist.AssistConfig; only the keys given are passed on."""
    kernel: Literal["poly", "rbf"] | None = None
    degree: Annotated[int, Field(ge=1, le=10)] | None = None
    gamma: Pos | None = None
    coef0: Annotated[float, Field(allow_inf_nan=False)] | None = None
    window: Annotated[int, Field(ge=3, le=10000)] | None = None
    components: Annotated[int, Field(ge=1, le=64)] | Literal["auto"] | None = None
    ridge: NonNeg | None = None
    gamma1: NonNeg | None = None
    gamma2: NonNeg | None = None
    confidence: Literal["none", "c1", "c3", "fixed", "oracle"] | None = None
    fixed_confidence: Prob | None = None
    max_confidence: Prob | None = None
    normal_only: bool | None = None
    spacing_m: NonNeg | None = None
    variant: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    max_components: Annotated[int, Field(ge=1, le=64)] | None = None
    auto_smooth: Annotated[int, Field(ge=1, le=1000)] | None = None
    route: Literal["auto", "exact", "gram", "explicit"] | None = None
    normalize: bool | None = None
    renorm_tol: Pos | None = None
    min_scale: NonNeg | None = None
    min_motion: NonNeg | None = None


class Degradation(_Strict):
    """Input degradation; 0 means off for every key."""
    latency_ms: Annotated[float, Field(ge=0.0, le=5000.0)] | None = None
    rate_hz: Annotated[float, Field(ge=0.0, le=1000.0)] | None = None
    quantize_levels: Annotated[int, Field(ge=0, le=1000)] | None = None


DEGRADATION_OFF = {"latency_ms": 0.0, "rate_hz": 0.0, "quantize_levels": 0}


class Level(_Strict):
    """What one factor level (or one condition cell) sets."""
    label: str | None = None
    task: str | None = None
    assistance: Assistance | None = None
    degradation: Degradation | None = None
    overlays: list[Overlay] | None = None      # added to display.overlays for this level
    instructions: str | None = None


class StudyInfo(_Strict):
    name: str
    title: str = ""
    description: str = ""


class Design(_Strict):
    factors: dict[str, list[str]] = Field(min_length=1)
    repetitions: Annotated[int, Field(ge=1, le=100)] = 1
    counterbalance: Literal["williams", "full", "random", "fixed"] = "williams"
    block_by: list[str] = []
    block_order: Literal["williams", "full", "random", "fixed"] = "williams"
    repetition_order: Literal["consecutive", "cycle"] = "consecutive"
    participants: Annotated[int, Field(ge=1, le=10000)] | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    task: str | None = None


class Control(_Strict):
    v_max: Annotated[float, Field(gt=0.0, le=1.0)] = 0.08
    deadzone: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.15
    sensitivity: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0


class Display(_Strict):
    overlays: list[Overlay] = []


class Timing(_Strict):
    time_limit_s: Annotated[float, Field(gt=0.0, le=3600.0)] | None = None   # None: the task's own
    time_limits: dict[str, Annotated[float, Field(gt=0.0, le=3600.0)]] = {}
    ready_countdown_s: Annotated[float, Field(ge=0.0, le=60.0)] = 3.0


class Breaks(_Strict):
    every: Annotated[int, Field(ge=0)] = 0
    min_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 0.0
    between_blocks: bool = True


class Likert(_Strict):
    id: str
    prompt: str = Field(min_length=1)
    points: Annotated[int, Field(ge=2, le=11)] = 7
    low: str = ""
    high: str = ""


PAPER_LIKERT = Likert(id="intelligence", prompt="How intelligent was the robot?",
                      points=7, low="not at all intelligent", high="very intelligent")


class Questionnaire(_Strict):
    likert: list[Likert] = [PAPER_LIKERT]
    nasa_tlx: bool = False
    ask: Literal["every_trial", "last_repetition"] = "every_trial"


class Training(_Strict):
    trials: Annotated[int, Field(ge=0, le=50)] = 1
    task: str = "practice"
    time_limit_s: Annotated[float, Field(gt=0.0, le=3600.0)] | None = None
    assistance: Assistance = Assistance(confidence="none")
    degradation: Degradation = Degradation()
    instructions: str = "Practice: drive the arm along the path to the goal. Nothing is recorded for analysis."


class Instructions(_Strict):
    consent: str = "This study records your joystick input and the robot's motion. Participation is voluntary."
    welcome: str = "Move the arm with the left stick and follow the highlighted path to the goal."
    main: str = "The main part begins now."
    trial: str = "Trial {n} of {total}: follow the path to the goal."
    break_text: str = "Take a short break."
    done: str = "Thank you, the session is complete."


class ProtocolModel(_Strict):
    version: Literal[1] = 1
    study: StudyInfo
    design: Design
    assistance: Assistance = Assistance()
    degradation: Degradation = Degradation()
    levels: dict[str, dict[str, Level]] = {}
    conditions: dict[str, Level] = {}
    control: Control = Control()
    display: Display = Display()
    timing: Timing = Timing()
    breaks: Breaks = Breaks()
    questionnaire: Questionnaire = Questionnaire()
    training: Training = Training()
    instructions: Instructions = Instructions()


# ---------------------------------------------------------------- result
@dataclass(frozen=True)
class Condition:
    id: str                      # levels joined by "-" in factor order, e.g. "c1-line"
    factors: dict[str, str]
    task: str
    assistance: dict[str, Any]
    degradation: dict[str, Any]
    instructions: str = ""
    overlays: tuple[str, ...] = ()


@dataclass(frozen=True)
class Protocol:
    path: str
    model: ProtocolModel
    raw: dict[str, Any]
    text: str
    sha256: str
    conditions: list[Condition]
    warnings: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.model.study.name

    @property
    def factors(self) -> list[str]:
        return list(self.model.design.factors)

    @property
    def within_factors(self) -> list[str]:
        return [f for f in self.factors if f not in self.model.design.block_by]

    def condition(self, cid: str) -> Condition:
        for c in self.conditions:
            if c.id == cid:
                return c
        raise KeyError(cid)

    def time_limit(self, task: str) -> float:
        """timing.time_limits[task], else timing.time_limit_s, else the task's own limit."""
        t = self.model.timing
        if task in t.time_limits:
            return float(t.time_limits[task])
        if t.time_limit_s is not None:
            return float(t.time_limit_s)
        return task_time_limit(task)


def condition_id(levels: list[str]) -> str:
    return "-".join(levels)


def sequences_needed(scheme: str, n: int) -> int | None:
    """Participants per complete counterbalancing cycle (None: no cycle, e.g. random)."""
    if scheme == "williams":
        return n if n % 2 == 0 or n == 1 else 2 * n
    if scheme == "full":
        return math.factorial(n)
    if scheme == "fixed":
        return 1
    return None


def participants_multiple(model: ProtocolModel) -> int | None:
    d = model.design
    within = [f for f in d.factors if f not in d.block_by]
    n_within = math.prod(len(d.factors[f]) for f in within)
    n_blocks = math.prod(len(d.factors[f]) for f in d.block_by) if d.block_by else 1
    need_w = sequences_needed(d.counterbalance, n_within)
    need_b = sequences_needed(d.block_order, n_blocks) if d.block_by else 1
    if need_w is None or need_b is None:
        return None
    return need_w * need_b


# ---------------------------------------------------------------- loading
def load_protocol(path: str | Path) -> Protocol:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProtocolError(str(path), [("", "file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProtocolError(str(path), [("", f"cannot read file ({exc})")]) from None
    return parse_protocol(text, str(path))


def parse_protocol(text: str, file: str = "<protocol>") -> Protocol:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(file, [("", f"not valid TOML: {exc}")]) from None
    return protocol_from_dict(raw, file, text)


def protocol_from_dict(raw: dict, file: str = "<protocol>", text: str = "") -> Protocol:
    try:
        model = ProtocolModel.model_validate(raw)
    except ValidationError as exc:
        raise ProtocolError(file, _merge([(_loc(e["loc"]), e) for e in exc.errors()])) from None
    errors: list[tuple[str, str]] = []
    warnings: list[str] = []
    conditions = _check_and_expand(model, errors, warnings)
    if errors:
        raise ProtocolError(file, errors)
    sha = hashlib.sha256(text.encode("utf-8")).hexdigest() if text else ""
    return Protocol(file, model, raw, text, sha, conditions, warnings)


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("list[str]", "int", "float", "str", "bool") or "[" in str(part) or part.startswith(
                ("function-", "literal[", "constrained-")):
            continue  # pydantic's union-branch labels are noise to a protocol author
        else:
            out += ("." if out else "") + str(part)
    return out


def _merge(errs: list[tuple[str, dict]]) -> list[tuple[str, str]]:
    """One message per key: a union's branches become 'expected A or B'."""
    by: dict[str, list[dict]] = {}
    for loc, e in errs:
        by.setdefault(loc, []).append(e)
    out = []
    for loc, es in by.items():
        if len(es) == 1:
            out.append((loc, _message(es[0])))
        else:
            what = " or ".join(e["msg"].removeprefix("Input should be ").removeprefix("input should be ")
                               for e in es)
            out.append((loc, f"expected {what} (got {es[0].get('input')!r})"))
    return out


def _message(err: dict) -> str:
    kind, msg, got = err["type"], err["msg"], err.get("input")
    if kind == "extra_forbidden":
        return "unknown key (not part of the protocol format; see docs/protocols.md)"
    if kind == "missing":
        return "required key is missing"
    shown = repr(got) if not isinstance(got, dict) else "a table"
    return f"{msg[0].lower()}{msg[1:]} (got {shown})"


def _check_and_expand(m: ProtocolModel, errors: list, warnings: list) -> list[Condition]:
    tasks = known_tasks()
    d = m.design

    def task_ok(name: str, path: str) -> bool:
        if name not in tasks:
            errors.append((path, f"unknown task {name!r}; expected one of {', '.join(tasks)}"))
            return False
        return True

    if not STUDY_RE.fullmatch(m.study.name):
        errors.append(("study.name", f"{m.study.name!r} is not a usable directory name; expected "
                       "letters, digits, '-' and '_' (at most 64, starting with a letter or digit)"))
    for f, levels in d.factors.items():
        if not NAME_RE.fullmatch(f):
            errors.append((f"design.factors.{f}", "factor name must start with a letter and hold only "
                           "letters, digits and '_' (at most 32)"))
        if f in RESERVED_COLUMNS:
            errors.append((f"design.factors.{f}", f"{f!r} is a trials.csv column; choose another factor name"))
        if not levels:
            errors.append((f"design.factors.{f}", "at least one level expected"))
        for i, lv in enumerate(levels):
            if not NAME_RE.fullmatch(lv):
                errors.append((f"design.factors.{f}[{i}]", f"level {lv!r} must start with a letter and hold only "
                               "letters, digits and '_' (at most 32)"))
            if levels.index(lv) != i:
                errors.append((f"design.factors.{f}[{i}]", f"duplicate level {lv!r}"))
            if f == "task":
                task_ok(lv, f"design.factors.task[{i}]")
    for i, b in enumerate(d.block_by):
        if b not in d.factors:
            errors.append((f"design.block_by[{i}]", f"unknown factor {b!r}; expected one of {', '.join(d.factors)}"))
        elif d.block_by.index(b) != i:
            errors.append((f"design.block_by[{i}]", f"factor {b!r} listed twice"))
    if d.task is not None:
        task_ok(d.task, "design.task")
    task_ok(m.training.task, "training.task")
    for t in m.timing.time_limits:
        task_ok(t, f"timing.time_limits.{t}")
    ids = [q.id for q in m.questionnaire.likert]
    for i, q in enumerate(m.questionnaire.likert):
        if not NAME_RE.fullmatch(q.id):
            errors.append((f"questionnaire.likert[{i}].id", "item id must start with a letter and hold only "
                           "letters, digits and '_'"))
        if ids.index(q.id) != i:
            errors.append((f"questionnaire.likert[{i}].id", f"duplicate item id {q.id!r}"))
    _check_template(m.instructions.trial, "instructions.trial", errors)
    if errors:  # the expansion below needs sound factors
        return []

    for f, table in m.levels.items():
        if f not in d.factors:
            errors.append((f"levels.{f}", f"unknown factor {f!r}; expected one of {', '.join(d.factors)}"))
            continue
        for lv, level in table.items():
            if lv not in d.factors[f]:
                errors.append((f"levels.{f}.{lv}", f"unknown level {lv!r} of factor {f!r}; expected one of "
                               f"{', '.join(d.factors[f])}"))
            elif level.task is not None:
                if f == "task":
                    errors.append((f"levels.task.{lv}.task", "the levels of factor 'task' are the tasks; "
                                   "do not set task here"))
                else:
                    task_ok(level.task, f"levels.{f}.{lv}.task")

    names = list(d.factors)
    cells = list(itertools.product(*(d.factors[f] for f in names)))
    valid_ids = {condition_id(list(c)) for c in cells}
    for cid, level in m.conditions.items():
        if cid not in valid_ids:
            errors.append((f"conditions.{cid}", f"unknown condition {cid!r}; conditions are the factor levels "
                           f"joined by '-' in factor order, e.g. {sorted(valid_ids)[0]!r}"))
        elif level.task is not None:
            task_ok(level.task, f"conditions.{cid}.task")

    within = [f for f in names if f not in d.block_by]
    n_within = math.prod(len(d.factors[f]) for f in within)
    n_blocks = math.prod(len(d.factors[f]) for f in d.block_by) if d.block_by else 1
    for scheme, n, key in ((d.counterbalance, n_within, "design.counterbalance"),
                           (d.block_order, n_blocks, "design.block_order")):
        if scheme == "full" and n > MAX_FULL_PERMUTATION:
            errors.append((key, f"full permutation of {n} conditions needs {math.factorial(n)} participants; "
                           f"expected at most {MAX_FULL_PERMUTATION} conditions (use 'williams')"))
    if d.participants is not None and not errors:
        need = participants_multiple(m)
        if need is not None and d.participants % need:
            errors.append(("design.participants", f"{d.participants} participants cannot balance this design "
                           f"({d.counterbalance} over {n_within} conditions"
                           + (f", {d.block_order} over {n_blocks} blocks" if d.block_by else "")
                           + f"); expected a multiple of {need}"))
    if errors:
        return []

    out = []
    for cell in cells:
        levels = dict(zip(names, cell))
        cid = condition_id(list(cell))
        task, src_task = d.task, ("design.task" if d.task is not None else None)
        assist = m.assistance.model_dump(exclude_none=True)
        degr = {**DEGRADATION_OFF, **m.degradation.model_dump(exclude_none=True)}
        set_by: dict[str, str] = {}
        texts = []
        overlays = list(m.display.overlays)
        for f, lv in levels.items():
            level = m.levels.get(f, {}).get(lv, Level())
            setter = (lv, "design.factors.task") if f == "task" else None
            if level.task is not None:
                setter = (level.task, f"levels.{f}.{lv}.task")
            if setter:
                if src_task is not None:
                    errors.append((setter[1], f"condition {cid!r} gets its task from both {src_task} and "
                                   f"{setter[1]}; set it in one place"))
                task, src_task = setter
            for sect, target in (("assistance", assist), ("degradation", degr)):
                part = getattr(level, sect)
                for k, v in (part.model_dump(exclude_none=True) if part else {}).items():
                    key = f"{sect}.{k}"
                    if key in set_by:
                        errors.append((f"levels.{f}.{lv}.{key}", f"condition {cid!r} gets {key} from both "
                                       f"{set_by[key]} and levels.{f}.{lv}; set it in "
                                       f"[conditions.{cid}.{sect}] instead"))
                    set_by[key] = f"levels.{f}.{lv}"
                    target[k] = v
            if level.instructions:
                texts.append(level.instructions)
            overlays += [o for o in (level.overlays or []) if o not in overlays]
        over = m.conditions.get(cid)
        if over is not None:
            if over.task is not None:
                task = over.task
            if over.assistance:
                assist.update(over.assistance.model_dump(exclude_none=True))
            if over.degradation:
                degr.update(over.degradation.model_dump(exclude_none=True))
            if over.instructions:
                texts.append(over.instructions)
            overlays += [o for o in (over.overlays or []) if o not in overlays]
        if task is None:
            errors.append(("design.task", f"condition {cid!r} has no task; expected a factor named 'task', "
                           "design.task, or a 'task' key in a level"))
            continue
        if degr["quantize_levels"] == 1:
            errors.append((f"conditions.{cid}.degradation.quantize_levels",
                           "1 level would freeze the stick; expected 0 (off) or at least 2"))
        out.append(Condition(cid, levels, task, assist, degr, "\n".join(texts), tuple(overlays)))
    main_tasks = {c.task for c in out}
    if m.training.trials and m.training.task in main_tasks:
        warnings.append(f"training.task {m.training.task!r} is also a main task: practice will teach that path")
    if d.participants is None and participants_multiple(m):
        warnings.append(f"design.participants not set; the design balances for multiples of "
                        f"{participants_multiple(m)} participants")
    return out


def _check_template(text: str, path: str, errors: list) -> None:
    allowed = {"n", "total", "task", "condition"}
    try:
        fields = {f for _, f, _, _ in string.Formatter().parse(text) if f is not None}
    except ValueError as exc:
        errors.append((path, f"bad placeholder ({exc}); use {{n}}, {{total}}, {{task}} or {{condition}}"))
        return
    bad = fields - allowed
    if bad:
        errors.append((path, f"unknown placeholder {{{sorted(bad)[0]}}}; expected one of "
                       + ", ".join("{" + a + "}" for a in sorted(allowed))))
