"""Analysis of recorded studies (reads data/ through study.storage only).

`constraint-study analyze` (analysis/cli.py) runs analysis.run.analyze and
write_outputs: aggregate.py (trials -> cell means), rm_anova.py (F tests,
sphericity), posthoc.py (Tukey HSD, Holm), stats.py (one measure), figures.py,
report.py, apa.py. synthetic.py writes studies with known effects for tests,
the benchmark and trying the report.
"""
