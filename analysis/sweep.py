"""`constraint-study sweep --out DIR`: the paper's Fig. 3 on synthetic noisy traces.

For each of the paper's three paths (line, arc, semicircle from study.tasks) a
synthetic operator trace moves back and forth along the path at the operator's
speed, with Gaussian position noise (i.i.d. by default, or correlated over
--noise-tau-s). Each tick the moving-window KPCA takes the newest state and the
next noisy state is projected, Gamma(P s), as the assistant would do with s_user.

  (a) kernel: polynomial degree 1-5 over a grid of gamma and coef0, and RBF,
      against the mean distance of Gamma(P s) from the true path;
  (b) horizon M against that distance (degree 3 and 2), and
  (c) against how much the inferred constraint changes from one tick to the next
      (mean movement of Gamma on the 20 newest window states);
  (d) the automatic number of components against every fixed D.

Writes sweep.csv (one row per path x kernel x M x D x seed), fig3a-d PNGs and
table.txt, and prints the table.
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:  # one BLAS thread: small matrices, shared machine (oversubscription costs 10-40x)
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - optional
    threadpool_limits = None

from scipy.spatial import cKDTree

from assist import Kernel, MovingWindowKPCA, choose_components
from assist.preimage import fit_preimages
from study.tasks import get_task

PATHS = ("line", "arc", "semicircle")
PROBES = 20          # newest window states on which the constraint change is measured
AUTO = "auto"
HORIZON_DEGREES = (3, 2)   # (b, c): the paper's degree 3, and degree 2 (best in (a) here)


@dataclass(frozen=True)
class Grid:
    degrees: tuple = (1, 2, 3, 4, 5)
    gammas: tuple = (0.5, 1.0, 2.0)
    coef0s: tuple = (0.5, 1.0, 2.0)
    rbf_gammas: tuple = (0.25, 0.5, 1.0, 2.0)
    windows: tuple = (25, 50, 100, 150, 250, 400)
    kernel_window: int = 150
    max_components: int = 6
    seeds: tuple = (0,)
    eval_ticks: int = 240

    @classmethod
    def full(cls) -> "Grid":
        return cls(gammas=(0.25, 0.5, 1.0, 2.0, 4.0), coef0s=(0.0, 0.5, 1.0, 2.0, 4.0),
                   rbf_gammas=(0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0),
                   windows=(25, 50, 100, 150, 250, 400, 600, 1000), seeds=(0, 1, 2), eval_ticks=500)


@dataclass(frozen=True)
class Trace:
    clean: np.ndarray   # (n, 2) points on the path
    noisy: np.ndarray   # (n, 2) what the window sees


def make_trace(path: str, n: int, *, step_m: float, noise_m: float, noise_tau_s: float,
               rate_hz: float, seed: int) -> Trace:
    """Back and forth along the path at step_m per tick, plus Gaussian noise of std noise_m."""
    task = get_task(path)
    L = task.length
    sigma = (np.arange(n) * step_m) % (2 * L)
    sigma = np.where(sigma > L, 2 * L - sigma, sigma)  # ping-pong
    clean = np.array([task.point_at(s) for s in sigma])
    rng = np.random.default_rng(seed)
    white = rng.normal(size=clean.shape)
    if noise_tau_s > 0:  # AR(1) with the same stationary std
        rho = np.exp(-1.0 / (rate_hz * noise_tau_s))
        noise = np.empty_like(white)
        noise[0] = white[0]
        for i in range(1, n):
            noise[i] = rho * noise[i - 1] + np.sqrt(1 - rho * rho) * white[i]
        white = noise
    return Trace(clean, clean + noise_m * white)


class _PathDistance:
    """Distance to the true path through a KD-tree on a 0.2 mm resampling of it."""

    def __init__(self, path: str):
        poly = get_task(path).polyline
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        fine = np.linspace(0, s[-1], int(s[-1] / 2e-4) + 2)
        self.tree = cKDTree(np.c_[np.interp(fine, s, poly[:, 0]), np.interp(fine, s, poly[:, 1])])

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.tree.query(X)[0]


def evaluate(trace: Trace, dist: _PathDistance, kernel: Kernel, window: int, max_components: int,
             ridge: float = 1e-3, auto_smooth: int = 9) -> dict:
    """One pass over a trace; errors and changes for every fixed D in 1..max and for auto D."""
    X = trace.noisy
    k = MovingWindowKPCA(kernel, X.shape[1], window, max_components)
    keys = list(range(1, max_components + 1)) + [AUTO]
    proj = {d: [] for d in keys}
    change = {d: [] for d in keys}
    prev_probe = {d: None for d in keys}
    auto_d = []
    queries = []
    for t in range(len(X) - 1):
        k.push(X[t])
        if not k.full:
            continue
        Zw = k.window_scores()
        Yw = k.normalised(k.states)
        Dv = Zw.shape[1]
        probes = k.states[-PROBES - 1:]            # last tick's probes + the newest state
        Zp = k.scores(np.vstack([X[t + 1][None], probes]))
        d_auto, _ = choose_components(Zw, Yw, ridge, auto_smooth)
        auto_d.append(d_auto)
        queries.append(X[t + 1])
        family = fit_preimages(Zw, Yw, ridge)
        for key in keys:
            D = min(d_auto if key == AUTO else key, Dv)
            out = k.center + k.scale * family[D - 1](Zp[:, :D])
            proj[key].append(out[0])
            if prev_probe[key] is not None:
                change[key].append(np.linalg.norm(out[1:-1] - prev_probe[key], axis=1).mean())
            prev_probe[key] = out[2:]
    raw = dist(np.array(queries)).mean()
    res = {}
    for key in keys:
        err = dist(np.array(proj[key])).mean()
        res[key] = dict(raw_error_m=raw, proj_error_m=err, ratio=err / raw,
                        change_m=float(np.mean(change[key])) if change[key] else float("nan"))
    res[AUTO]["mean_auto_components"] = float(np.mean(auto_d))
    return res


def _kernels(grid: Grid) -> list[Kernel]:
    out = [Kernel("poly", d, g, c) for d, g, c in itertools.product(grid.degrees, grid.gammas, grid.coef0s)]
    return out + [Kernel("rbf", gamma=g) for g in grid.rbf_gammas]


def run_sweep(grid: Grid, *, noise_m: float = 0.005, step_m: float = 0.08 * 0.7 / 30,
              noise_tau_s: float = 0.0, rate_hz: float = 30.0, progress: bool = True):
    """All runs of the grid; returns a pandas DataFrame (one row per run and D)."""
    import pandas as pd
    from tqdm import tqdm

    jobs = [("kernel", p, kern, grid.kernel_window, s)
            for p in PATHS for kern in _kernels(grid) for s in grid.seeds]
    jobs += [("horizon", p, Kernel("poly", d, 1.0, 1.0), M, s)
             for d in HORIZON_DEGREES for p in PATHS for M in grid.windows for s in grid.seeds]
    dists = {p: _PathDistance(p) for p in PATHS}
    rows = []
    with (threadpool_limits(1) if threadpool_limits else contextlib.nullcontext()):
        for part, p, kern, M, seed in tqdm(jobs, desc="sweep", unit="run", disable=not progress,
                                           file=sys.stderr):
            n = M + grid.eval_ticks + 1
            tr = make_trace(p, n, step_m=step_m, noise_m=noise_m, noise_tau_s=noise_tau_s,
                            rate_hz=rate_hz, seed=1000 * seed + PATHS.index(p))
            res = evaluate(tr, dists[p], kern, M, grid.max_components)
            for D, r in res.items():
                rows.append(dict(part=part, path=p, kernel=kern.name,
                                 degree=kern.degree if kern.name == "poly" else 0,
                                 gamma=kern.gamma, coef0=kern.coef0 if kern.name == "poly" else 0.0,
                                 window=M, components=str(D), seed=seed, **r))
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------- summaries
def kernel_label(row) -> str:
    if row["kernel"] == "rbf":
        return f"rbf g={row['gamma']:g}"
    return f"poly{int(row['degree'])} g={row['gamma']:g} c={row['coef0']:g}"


def summarise(df):
    """The tables behind the figures, as DataFrames."""
    kern = df[df.part == "kernel"].copy()
    kern["label"] = kern.apply(kernel_label, axis=1)
    kern["family"] = np.where(kern.kernel == "rbf", "rbf", "poly" + kern.degree.astype(int).astype(str))
    # per kernel and path: error at auto D, and at the best fixed D for that path
    g = kern.groupby(["family", "label", "path", "components"], as_index=False).ratio.mean()
    auto = g[g.components == AUTO].pivot(index=["family", "label"], columns="path", values="ratio")
    best = g[g.components != AUTO].groupby(["family", "label", "path"]).ratio.min().unstack("path")
    kernels = auto.assign(worst_auto=auto.max(axis=1), mean_auto=auto.mean(axis=1),
                          worst_bestD=best.max(axis=1), mean_bestD=best.mean(axis=1)).reset_index()
    kernels = kernels.sort_values("worst_auto")
    # robustness of each family: median over its gamma/coef0 grid
    families = kernels.groupby("family")[["worst_auto", "mean_auto", "worst_bestD", "mean_bestD"]] \
        .median().sort_values("worst_auto")
    hor = df[df.part == "horizon"]
    horizon = hor.groupby(["degree", "path", "window", "components"], as_index=False)[["ratio", "change_m"]].mean()
    return kernels, families, horizon


def format_tables(df) -> str:
    kernels, families, horizon = summarise(df)
    lines = []
    w = lambda s: lines.append(s)  # noqa: E731
    w("Distance of Gamma(P s) from the true path / distance of s (ratio < 1: denoised)")
    w(f"(a) kernels at M = {int(df[df.part == 'kernel'].window.iloc[0])}, automatic D; "
      "best 10 by their worst path")
    w(f"{'kernel':24s} {'line':>7s} {'arc':>7s} {'semi':>7s} {'worst':>7s} {'worst@bestD':>12s}")
    for _, r in kernels.head(10).iterrows():
        w(f"{r.label:24s} {r.line:7.3f} {r.arc:7.3f} {r.semicircle:7.3f} {r.worst_auto:7.3f} {r.worst_bestD:12.3f}")
    w("")
    w("    kernel families, median over their gamma/coef0 grid (robustness)")
    w(f"{'family':8s} {'worst(auto)':>12s} {'mean(auto)':>11s} {'worst(bestD)':>13s} {'mean(bestD)':>12s}")
    for fam, r in families.iterrows():
        w(f"{fam:8s} {r.worst_auto:12.3f} {r.mean_auto:11.3f} {r.worst_bestD:13.3f} {r.mean_bestD:12.3f}")
    w("")
    for deg in sorted(horizon.degree.unique(), reverse=True):
        w(f"(b, c) horizon M, poly{deg} g=1 c=1: ratio and constraint change per tick (mm), automatic D")
        w(f"{'M':>5s} " + " ".join(f"{p[:5]:>6s} {'chg':>6s}" for p in PATHS))
        a = horizon[(horizon.components == AUTO) & (horizon.degree == deg)]
        for M in sorted(a.window.unique()):
            cells = []
            for p in PATHS:
                r = a[(a.window == M) & (a.path == p)].iloc[0]
                cells.append(f"{r.ratio:6.3f} {1e3 * r.change_m:6.2f}")
            w(f"{int(M):5d} " + " ".join(cells))
        w("")
    sel = df[(df.part == "kernel") & (df.kernel == "poly") & (df.degree == 3) & (df.gamma == 1.0)
             & (df.coef0 == 1.0)]
    if len(sel):
        w("(d) number of components: ratio per fixed D and automatic (poly3 g=1 c=1, M = "
          f"{int(sel.window.iloc[0])}); auto-D = mean automatic choice")
        kd = sel.groupby(["path", "components"]).ratio.mean().unstack("components")
        cols = [c for c in kd.columns if c != AUTO] + [AUTO]
        auto_mean = sel[sel.components == AUTO].groupby("path").mean_auto_components.mean()
        w(f"{'path':11s} " + " ".join(f"{c:>6s}" for c in cols) + "  auto-D")
        for p in PATHS:
            w(f"{p:11s} " + " ".join(f"{kd.loc[p, c]:6.3f}" for c in cols) + f"  {auto_mean[p]:5.2f}")
    return "\n".join(lines)


# ------------------------------------------------------------------------- figures
def _m_axis(ax, windows) -> None:
    ax.set_xscale("log")
    ax.set_xticks(sorted(int(w) for w in windows))
    ax.set_xticklabels([str(int(w)) for w in sorted(windows)])
    ax.minorticks_off()
    ax.set_xlabel("horizon M (states)")


def write_figures(df, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kernels, families, horizon = summarise(df)
    paths = []
    # (a) per path: each family's spread over its grid (auto D)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    fams = [f for f in ["poly1", "poly2", "poly3", "poly4", "poly5", "rbf"] if f in set(kernels.family)]
    for ax, p in zip(axes, PATHS):
        data = [kernels[kernels.family == f][p].values for f in fams]
        ax.boxplot(data, tick_labels=fams, showfliers=True)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_title(p)
        ax.set_yscale("log")
    axes[0].set_ylabel("error ratio |Gamma(Ps) - path| / |s - path|")
    fig.suptitle("(a) kernel choice (spread over gamma, coef0; automatic D)")
    fig.tight_layout()
    paths.append(out / "fig3a_kernels.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    # (b, c) horizon
    for tag, col, ylabel, scale in [("b", "ratio", "error ratio", 1.0),
                                    ("c", "change_m", "constraint change per tick (mm)", 1e3)]:
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        for deg, ls in zip(sorted(horizon.degree.unique(), reverse=True), ("-", "--", ":")):
            for i, p in enumerate(PATHS):
                h = horizon[(horizon.path == p) & (horizon.components == AUTO) & (horizon.degree == deg)]
                ax.plot(h.window, scale * h[col], marker="o", ls=ls, color=f"C{i}", label=f"{p}, poly{deg}")
        _m_axis(ax, horizon.window.unique())
        ax.set_yscale("log")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
        ax.set_title(f"({tag}) horizon, automatic D")
        fig.tight_layout()
        paths.append(out / f"fig3{tag}_horizon_{'error' if tag == 'b' else 'change'}.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    # (d) components
    fig, ax = plt.subplots(figsize=(6, 3.8))
    sel = horizon[horizon.degree == 3]
    for p in PATHS:
        h = sel[sel.path == p]
        fixed = h[h.components != AUTO].groupby("window").ratio.min()
        auto = h[h.components == AUTO].set_index("window").ratio
        line, = ax.plot(fixed.index, fixed.values, ls="--", marker=".", label=f"{p}: best fixed D")
        ax.plot(auto.index, auto.values, marker="o", color=line.get_color(), label=f"{p}: automatic D")
    _m_axis(ax, horizon.window.unique())
    ax.set_yscale("log")
    ax.set_ylabel("error ratio")
    ax.legend(fontsize=7)
    ax.set_title("(d) poly3: automatic D against the best fixed D per path")
    fig.tight_layout()
    paths.append(out / "fig3d_components.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


# ------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder (created)")
    parser.add_argument("--full", action="store_true",
                        help="bigger grid: 5x5 gamma/coef0, 7 RBF widths, M up to 1000, 3 seeds")
    parser.add_argument("--noise-m", type=float, default=0.005, help="noise std in metres (0.005)")
    parser.add_argument("--noise-tau-s", type=float, default=0.0,
                        help="noise correlation time in s; 0 = independent per tick (default)")
    parser.add_argument("--speed-mps", type=float, default=0.056,
                        help="operator speed along the path, m/s (0.056 = 0.7 of 8 cm/s)")
    parser.add_argument("--rate-hz", type=float, default=30.0, help="tick rate (30)")
    parser.add_argument("--windows", help="comma-separated horizons M for (b, c), e.g. 25,50,100")
    parser.add_argument("--degrees", help="comma-separated polynomial degrees (1,2,3,4,5)")
    parser.add_argument("--gammas", help="comma-separated polynomial gammas (0.5,1,2)")
    parser.add_argument("--coef0s", help="comma-separated polynomial coef0 values (0.5,1,2)")
    parser.add_argument("--rbf-gammas", help="comma-separated RBF gammas (0.25,0.5,1,2)")
    parser.add_argument("--kernel-window", type=int, help="M used for the kernel comparison (150)")
    parser.add_argument("--eval-ticks", type=int, help="ticks evaluated after the window fills (240)")
    parser.add_argument("--seeds", type=int, help="number of noise seeds per run (1; --full: 3)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _numbers(text: str, name: str, kind, lo: float, strict: bool) -> tuple:
    try:
        vals = tuple(kind(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--{name} expects comma-separated {kind.__name__}s, got {text!r}") from None
    if not vals or any(not np.isfinite(v) or v < lo or (strict and v == lo) for v in vals):
        raise ValueError(f"--{name}: every value must be {'>' if strict else '>='} {lo}, got {text!r}")
    return vals


def _override(grid: Grid, args) -> Grid:
    """The grid with the command line's choices applied (ValueError names the option)."""
    kw = dict(grid.__dict__)
    specs = [("windows", "windows", int, grid.max_components, True), ("degrees", "degrees", int, 1, False),
             ("gammas", "gammas", float, 0, True), ("coef0s", "coef0s", float, 0, False),
             ("rbf_gammas", "rbf-gammas", float, 0, True)]
    for attr, name, kind, lo, strict in specs:
        text = getattr(args, attr, None)
        if text:
            kw[attr] = _numbers(text, name, kind, lo, strict)
    if getattr(args, "kernel_window", None) is not None:
        if args.kernel_window <= grid.max_components:
            raise ValueError(f"--kernel-window must exceed {grid.max_components}")
        kw["kernel_window"] = args.kernel_window
    if getattr(args, "eval_ticks", None) is not None:
        if args.eval_ticks < 2:
            raise ValueError("--eval-ticks must be >= 2")
        kw["eval_ticks"] = args.eval_ticks
    if getattr(args, "seeds", None) is not None:
        if args.seeds < 1:
            raise ValueError("--seeds must be >= 1")
        kw["seeds"] = tuple(range(args.seeds))
    return Grid(**kw)


def run(args: argparse.Namespace) -> int:
    for name in ("noise_m", "speed_mps", "rate_hz"):
        v = getattr(args, name)
        if not (np.isfinite(v) and v > 0):
            print(f"sweep: --{name.replace('_', '-')} must be a positive number, got {v}", file=sys.stderr)
            return 2
    if not (np.isfinite(args.noise_tau_s) and args.noise_tau_s >= 0):
        print(f"sweep: --noise-tau-s must be >= 0, got {args.noise_tau_s}", file=sys.stderr)
        return 2
    grid = Grid.full() if args.full else Grid()
    try:
        grid = _override(grid, args)
    except ValueError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df = run_sweep(grid, noise_m=args.noise_m, step_m=args.speed_mps / args.rate_hz,
                   noise_tau_s=args.noise_tau_s, rate_hz=args.rate_hz, progress=not args.no_progress)
    df.to_csv(out / "sweep.csv", index=False)
    figs = write_figures(df, out)
    text = format_tables(df)
    (out / "table.txt").write_text(text + "\n")
    print(text)
    print(f"\nwrote {out / 'sweep.csv'}, {out / 'table.txt'}, " + ", ".join(f.name for f in figs))
    return 0
