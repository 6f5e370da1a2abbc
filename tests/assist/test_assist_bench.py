"""The kpca benchmark at toy sizes: its accuracy columns and JSON are right (no timing asserts)."""
import argparse
import json

from benchmarks import bench_kpca


def test_bench_kpca_reports_exact_routes_and_writes_json(tmp_path, capsys):
    p = argparse.ArgumentParser()
    bench_kpca.add_arguments(p)
    out = tmp_path / "b.json"
    args = p.parse_args(["--windows", "40,80", "--steps", "12", "--baseline-every", "4",
                         "--sklearn-reps", "1", "--step-window", "40", "--json", str(out)])
    assert bench_kpca.run(args) == 0
    res = json.loads(out.read_text())
    assert res["windows"] == [40, 80]
    for M in ("40", "80"):
        b = res["by_window"][M]
        for route in ("gram", "gram_rbf", "explicit"):
            assert b[route]["max_rel_projection_error"] < 1e-8
            assert b[route]["n"] == 12 and b[route]["median_ms"] > 0
        assert b["exact"]["n"] == 3 and b["sklearn"]["n"] == 1
    assert set(res["assistant_step"]) and "targets" not in res  # targets only with M = 1000
    text = capsys.readouterr().out
    assert "gram vs exact" in text and "ConstraintAssistant.step at M = 40" in text


def test_bench_kpca_rejects_bad_windows(capsys):
    p = argparse.ArgumentParser()
    bench_kpca.add_arguments(p)
    assert bench_kpca.run(p.parse_args(["--windows", "4,x"])) == 2
    assert "--windows" in capsys.readouterr().err
