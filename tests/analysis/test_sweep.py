"""The Fig. 3 sweep on a small grid: its numbers must make sense, not just exist."""
import argparse

import numpy as np
import pandas as pd
import pytest
from threadpoolctl import threadpool_limits

from analysis import sweep
from analysis.sweep import AUTO, Grid, make_trace, run_sweep

SMALL = Grid(degrees=(3, 5), gammas=(1.0,), coef0s=(1.0,), rbf_gammas=(1.0,), windows=(30, 150),
             kernel_window=150, eval_ticks=120)


@pytest.fixture(scope="module")
def df():
    with threadpool_limits(1):
        return run_sweep(SMALL, progress=False)


def ratio(df, **sel):
    m = np.ones(len(df), bool)
    for k, v in sel.items():
        m &= df[k].values == v
    assert m.sum() == 1, sel
    return float(df[m].ratio.iloc[0])


def test_rows_cover_the_grid(df):
    # kernel part: 3 paths x 3 kernels x (6 fixed D + auto); horizon: 2 degrees x 3 x 2 x 7
    assert len(df) == 3 * 3 * 7 + 2 * 3 * 2 * 7
    assert set(df.components) == {"1", "2", "3", "4", "5", "6", AUTO}
    assert (df.raw_error_m > 0).all() and np.isfinite(df.ratio).all()
    # noise std 5 mm in 2-D: the raw distance to the path is about 0.8 sigma
    assert df.raw_error_m.between(0.002, 0.006).all()


def test_the_known_good_kernel_beats_a_bad_one(df):
    k = df[(df.part == "kernel") & (df.components == AUTO)]
    for p in ("line", "arc", "semicircle"):
        good = ratio(k, path=p, kernel="poly", degree=3)
        bad = ratio(k, path=p, kernel="poly", degree=5)
        assert good < bad
    # and the good one really denoises the line and the arc
    assert ratio(k, path="line", kernel="poly", degree=3) < 0.6
    assert ratio(k, path="arc", kernel="poly", degree=3) < 0.6


def test_a_longer_horizon_is_more_accurate_and_steadier(df):
    h = df[(df.part == "horizon") & (df.components == AUTO) & (df.degree == 3)]
    for p in ("line", "arc"):
        assert ratio(h, path=p, window=150) < ratio(h, path=p, window=30)
    for p in ("line", "arc", "semicircle"):
        short = h[(h.path == p) & (h.window == 30)].change_m.iloc[0]
        long = h[(h.path == p) & (h.window == 150)].change_m.iloc[0]
        assert long < short


def test_automatic_d_is_in_range_and_never_the_worst(df):
    k = df[(df.part == "kernel") & (df.kernel == "poly") & (df.degree == 3)]
    for p in ("line", "arc", "semicircle"):
        rows = k[k.path == p]
        auto = rows[rows.components == AUTO]
        assert 1 <= auto.mean_auto_components.iloc[0] <= 6
        assert auto.ratio.iloc[0] < rows[rows.components != AUTO].ratio.max()


def test_trace_goes_back_and_forth_with_the_requested_noise():
    tr = make_trace("line", 2000, step_m=0.002, noise_m=0.004, noise_tau_s=0.0, rate_hz=30, seed=1)
    assert np.std(tr.noisy - tr.clean) == pytest.approx(0.004, rel=0.05)
    x = tr.clean[:, 0]
    assert x.min() == pytest.approx(-0.2, abs=0.003) and x.max() == pytest.approx(0.2, abs=0.003)
    cor = make_trace("line", 2000, step_m=0.002, noise_m=0.004, noise_tau_s=0.5, rate_hz=30, seed=1)
    e = cor.noisy - cor.clean
    lag1 = np.corrcoef(e[:-1, 1], e[1:, 1])[0, 1]
    assert lag1 == pytest.approx(np.exp(-1 / 15), abs=0.03)


def _args(tmp_path, **kw):
    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    argv = ["--out", str(tmp_path), "--no-progress"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


def test_command_writes_csv_figures_and_table(tmp_path, capsys):
    args = _args(tmp_path, degrees="3", gammas="1", coef0s="1", rbf_gammas="1", windows="30,60",
                 kernel_window=60, eval_ticks=40)
    with threadpool_limits(1):
        assert sweep.run(args) == 0
    out = capsys.readouterr().out
    assert "(a) kernels" in out and "(b, c) horizon" in out and "(d) number of components" in out
    csv = pd.read_csv(tmp_path / "sweep.csv")
    assert {"path", "kernel", "degree", "gamma", "coef0", "window", "components", "ratio", "change_m"} <= set(csv)
    for name in ("fig3a_kernels.png", "fig3b_horizon_error.png", "fig3c_horizon_change.png",
                 "fig3d_components.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert (tmp_path / "table.txt").read_text().strip() in out


@pytest.mark.parametrize("kw, msg", [
    (dict(windows="3,10"), "--windows"),
    (dict(gammas="1,x"), "--gammas"),
    (dict(degrees="0"), "--degrees"),
    (dict(noise_m=-1), "--noise-m"),
    (dict(seeds=0), "--seeds"),
])
def test_command_rejects_bad_options(tmp_path, capsys, kw, msg):
    assert sweep.run(_args(tmp_path / "x", **kw)) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "x" / "sweep.csv").exists()
