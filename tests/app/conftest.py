"""Shared fixtures for the app tests: short protocols written into tmp_path."""
import textwrap

import pytest

SHORT = """
version = 1
[study]
name = "short"
[design]
factors = {{ assistance = ["none"] }}
task = "line"
repetitions = 1
counterbalance = "fixed"
[levels.assistance.none]
assistance = {{ confidence = "none" }}
[control]
v_max = 0.08
deadzone = 0.15
[display]
overlays = {overlays}
[timing]
time_limit_s = {limit}
ready_countdown_s = {countdown}
[breaks]
every = {breaks}
min_s = 0
[questionnaire]
nasa_tlx = {tlx}
[training]
trials = {practice}
time_limit_s = {practice_limit}
"""


def write_protocol(tmp_path, name="short.toml", *, limit=4.0, countdown=0.3, tlx=False, practice=1,
                   practice_limit=2.0, breaks=0, overlays='["timer"]'):
    p = tmp_path / name
    p.write_text(textwrap.dedent(SHORT.format(limit=limit, countdown=countdown, tlx=str(tlx).lower(),
                                              practice=practice, practice_limit=practice_limit,
                                              breaks=breaks, overlays=overlays)))
    return p


@pytest.fixture
def protocol_writer(tmp_path):
    """write_protocol bound to this test's tmp_path: protocol_writer(limit=..., tlx=...)."""
    return lambda **kw: write_protocol(tmp_path, **kw)
