"""`constraint-study bench kpca --windows 250,500,1000 --json out.json`.

Per window size M, side by side on the same sliding window (a noisy trace back and
forth along the semicircle, 2-D, D = 3 components):
  gram      incremental Gram route, polynomial kernel (degree 3), push + one projection
  gram_rbf  the same route with the RBF kernel (the kernel it exists for)
  explicit  explicit polynomial-feature route, push + one projection
  exact     baseline: form the centred Gram matrix and scipy eigh of its top D
  sklearn   baseline: refit scikit-learn KernelPCA on the window and transform
and the largest projection error of each incremental route against the exact solution.
Then the median of a whole ConstraintAssistant.step at M = 300 with the default config.
Timings are per call, in milliseconds, with BLAS limited to --threads threads.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import numpy as np
from scipy.linalg import eigh

D = 3
KERNEL = dict(degree=3, gamma=1.0, coef0=1.0)


def _trace(n: int, seed: int = 0) -> np.ndarray:
    """Back and forth along a 0.12 m semicircle at 1.9 mm per tick, 5 mm noise."""
    rng = np.random.default_rng(seed)
    L = np.pi * 0.12
    sigma = (np.arange(n) * 0.0019) % (2 * L)
    sigma = np.where(sigma > L, 2 * L - sigma, sigma)
    a = sigma / 0.12
    P = 0.12 * np.c_[-np.cos(a), np.sin(a)]
    return P + rng.normal(scale=0.005, size=P.shape)


def _stats(times: list[float]) -> dict:
    t = np.asarray(times) * 1e3
    return {"median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
            "mean_ms": float(t.mean()), "n": int(len(t))}


def _rel(a, b) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def bench_window(M: int, steps: int, baseline_every: int, sklearn_reps: int) -> dict:
    from sklearn.decomposition import KernelPCA

    from assist import Kernel, MovingWindowKPCA

    poly = Kernel("poly", **KERNEL)
    rbf = Kernel("rbf", gamma=1.0)
    X = _trace(M + steps + 1)
    models = {"gram": MovingWindowKPCA(poly, 2, M, D, route="gram"),
              "gram_rbf": MovingWindowKPCA(rbf, 2, M, D, route="gram"),
              "explicit": MovingWindowKPCA(poly, 2, M, D, route="explicit")}
    for m in models.values():
        m.extend(X[:M])
    times = {k: [] for k in [*models, "exact", "exact_rbf", "sklearn"]}
    err = {k: 0.0 for k in models}
    for i in range(steps):
        x, q = X[M + i], X[M + i + 1][None]
        for name, m in models.items():
            t0 = time.perf_counter()
            m.push(x)
            m.scores(q)
            times[name].append(time.perf_counter() - t0)
        if i % baseline_every == 0:
            for name, key in (("gram", "exact"), ("gram_rbf", "exact_rbf")):
                m = models[name]
                t0 = time.perf_counter()
                G = m._centred_gram()
                w, U = eigh(G, subset_by_index=[M - D, M - 1])
                times[key].append(time.perf_counter() - t0)
                # projection error of the incremental routes against this exact solution
                w, U = w[::-1], U[:, ::-1]
                A = U / np.sqrt(w)
                ref = (m._centred_rows(m.normalised(q)) @ A) @ A.T
                err[name] = max(err[name], _rel(m.projection_coefficients(q, D)[:, np.argsort(m.order())], ref))
            e = models["explicit"]
            Pw = e.kernel.features(e.normalised(e.states))
            Pc = Pw - Pw.mean(0)
            w, V = np.linalg.eigh(Pc.T @ Pc)
            V = V[:, ::-1][:, :D]
            phi = e.kernel.features(e.normalised(q)) - Pw.mean(0)
            err["explicit"] = max(err["explicit"], _rel(e.projection_features(q, D), (phi @ V) @ V.T))
        if i % baseline_every == 0 and len(times["sklearn"]) < sklearn_reps:
            m = models["gram"]
            Z = m.normalised(m.states)
            t0 = time.perf_counter()
            KernelPCA(n_components=D, kernel="poly", **KERNEL).fit(Z).transform(m.normalised(q))
            times["sklearn"].append(time.perf_counter() - t0)
    out = {k: _stats(v) for k, v in times.items()}
    for k in models:
        out[k]["max_rel_projection_error"] = err[k]
        out[k]["resolves"] = models[k].stats["resolves"]
        out[k]["renormalisations"] = models[k].stats["renormalisations"]
    base = out["exact"]["median_ms"]
    out["speedup_vs_exact"] = {k: base / out[k]["median_ms"] for k in ("gram", "explicit")}
    out["speedup_vs_exact"]["gram_rbf"] = out["exact_rbf"]["median_ms"] / out["gram_rbf"]["median_ms"]
    out["speedup_vs_sklearn"] = {k: out["sklearn"]["median_ms"] / out[k]["median_ms"] for k in models}
    return out


def bench_step(M: int, ticks: int) -> dict:
    from assist import AssistConfig, ConstraintAssistant

    out = {}
    for label, cfg in [("default (poly3, explicit, D=3)", AssistConfig(window=M)),
                       ("rbf (gram route, D=3)", AssistConfig(window=M, kernel="rbf")),
                       ("auto D (poly3, explicit)", AssistConfig(window=M, variant="auto_d"))]:
        X = _trace(M + ticks + 1, seed=1)
        a = ConstraintAssistant(cfg, 2)
        a.kpca.extend(X[:M])  # warm start; the assistant's own window fills below
        for i in range(M):
            a.step(X[i], X[i + 1])
        ts = []
        for i in range(M, M + ticks):
            t0 = time.perf_counter()
            a.step(X[i], X[i + 1])
            ts.append(time.perf_counter() - t0)
        out[label] = _stats(ts)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--windows", default="250,500,1000", help="window sizes M (250,500,1000)")
    parser.add_argument("--steps", type=int, default=200, help="incremental pushes timed per M (200)")
    parser.add_argument("--baseline-every", type=int, default=10,
                        help="time the exact baselines every this many pushes (10)")
    parser.add_argument("--sklearn-reps", type=int, default=8, help="KernelPCA refits per M (8)")
    parser.add_argument("--step-window", type=int, default=300, help="M for the whole-step timing (300)")
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (1; the machine is shared)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")


def _table(res: dict) -> str:
    rows = ["route        " + "".join(f"{'M=' + str(M):>22s}" for M in res["windows"]),
            "             " + "".join(f"{'median / p95 ms':>22s}" for _ in res["windows"])]
    for k in ("gram", "gram_rbf", "explicit", "exact", "exact_rbf", "sklearn"):
        cells = "".join(f"{res['by_window'][str(M)][k]['median_ms']:12.3f} /{res['by_window'][str(M)][k]['p95_ms']:8.3f}"
                        for M in res["windows"])
        rows.append(f"{k:13s}{cells}")
    rows.append("")
    for k in ("gram", "gram_rbf", "explicit"):
        cells = "".join(f"{res['by_window'][str(M)]['speedup_vs_exact'][k]:21.1f}x" for M in res["windows"])
        rows.append(f"{k + ' vs exact':13s}{cells}")
    for k in ("gram", "explicit"):
        cells = "".join(f"{res['by_window'][str(M)]['speedup_vs_sklearn'][k]:21.1f}x" for M in res["windows"])
        rows.append(f"{k + ' vs skl':13s}{cells}")
    for k in ("gram", "gram_rbf", "explicit"):
        cells = "".join(f"{res['by_window'][str(M)][k]['max_rel_projection_error']:22.1e}" for M in res["windows"])
        rows.append(f"{k + ' err':13s}{cells}")
    rows.append("")
    for k, v in res["growth_exponent"].items():
        rows.append(f"time ~ M^{v:.2f} from M={res['windows'][0]} to {res['windows'][-1]}: {k}")
    rows.append("")
    rows.append(f"ConstraintAssistant.step at M = {res['step_window']}:")
    for k, v in res["assistant_step"].items():
        rows.append(f"  {k:34s} median {v['median_ms']:.3f} ms, p95 {v['p95_ms']:.3f} ms")
    if res.get("targets"):
        rows.append("")
        for k, v in res["targets"].items():
            rows.append(f"target {k}: {v['value']:.2f} (want {v['want']}) {'PASS' if v['pass'] else 'MISS'}")
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    try:
        windows = [int(w) for w in args.windows.split(",")]
    except ValueError:
        print(f"bench kpca: --windows expects comma-separated integers, got {args.windows!r}", file=sys.stderr)
        return 2
    if min(windows) <= 2 * D or args.steps < 1 or args.baseline_every < 1 or args.threads < 1:
        print(f"bench kpca: windows must exceed {2 * D}; steps, baseline-every and threads must be >= 1",
              file=sys.stderr)
        return 2
    from threadpoolctl import threadpool_limits

    res = {"windows": windows, "components": D, "kernel": KERNEL, "threads": args.threads,
           "python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
           "by_window": {}}
    with threadpool_limits(args.threads):
        for M in windows:
            print(f"M = {M} ...", file=sys.stderr, flush=True)
            res["by_window"][str(M)] = bench_window(M, args.steps, args.baseline_every, args.sklearn_reps)
        res["step_window"] = args.step_window
        res["assistant_step"] = bench_step(args.step_window, max(args.steps, 100))
    lo, hi = str(windows[0]), str(windows[-1])
    span = math.log(windows[-1] / windows[0]) if windows[-1] > windows[0] else float("nan")
    res["growth_exponent"] = {k: math.log(res["by_window"][hi][k]["median_ms"] / res["by_window"][lo][k]["median_ms"]) / span
                              for k in ("gram", "gram_rbf", "explicit", "exact")}
    if "1000" in res["by_window"]:
        b = res["by_window"]["1000"]
        res["targets"] = {
            "gram_speedup_at_1000": {"value": b["speedup_vs_exact"]["gram"], "want": ">= 20",
                                     "pass": b["speedup_vs_exact"]["gram"] >= 20},
            "gram_growth_exponent": {"value": res["growth_exponent"]["gram"], "want": "<= 2.3",
                                     "pass": res["growth_exponent"]["gram"] <= 2.3},
            "explicit_speedup_at_1000": {"value": b["speedup_vs_exact"]["explicit"], "want": ">= 200",
                                         "pass": b["speedup_vs_exact"]["explicit"] >= 200},
            # the same 20x asked of the Gram route, with the kernel it exists for
            "gram_rbf_speedup_at_1000": {"value": b["speedup_vs_exact"]["gram_rbf"], "want": ">= 20",
                                         "pass": b["speedup_vs_exact"]["gram_rbf"] >= 20},
        }
    print(_table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
        print(f"wrote {args.json}")
    return 0
