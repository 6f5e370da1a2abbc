"""The input channel: validation, clamping, ordering, staleness, mapping."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from app.input import (InputChannel, InputError, parse_input, radial_deadzone,
                       screen_mapping)


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def msg(seq, axes=(0.0, 0.0), **kw):
    d = {"type": "input", "seq": seq, "t": 1000.0 + seq, "axes": list(axes),
         "a": False, "source": "gamepad", "focused": True}
    d.update(kw)
    return json.dumps(d)


def test_parse_clamps_axes_and_keeps_fields():
    m = parse_input(msg(3, axes=(2.5, -7.0), a=True, source="keyboard"))
    assert m.axes == (1.0, -1.0)
    assert m.seq == 3 and m.a is True and m.source == "keyboard"


@pytest.mark.parametrize("bad, field", [
    ({"seq": -1}, "seq"), ({"seq": 1.5}, "seq"), ({"seq": True}, "seq"),
    ({"axes": "up"}, "axes"), ({"axes": []}, "axes"), ({"axes": [0, None]}, "axes[1]"),
    ({"t": "now"}, "'t'"), ({"a": 1}, "'a'"), ({"source": "joystick"}, "source"),
    ({"focused": "yes"}, "focused"),
])
def test_parse_names_the_bad_field(bad, field):
    d = json.loads(msg(1))
    d.update(bad)
    with pytest.raises(InputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_input(d)


def test_parse_rejects_nan_and_huge_and_non_json():
    with pytest.raises(InputError, match="finite"):
        parse_input('{"seq": 1, "t": 1, "axes": [NaN, 0]}')
    with pytest.raises(InputError, match="bytes"):
        parse_input(b"x" * 10000)
    with pytest.raises(InputError, match="not JSON"):
        parse_input("{seq: 1")
    with pytest.raises(InputError, match="object"):
        parse_input("[1, 2]")


def test_radial_deadzone_is_zero_inside_and_continuous_outside():
    assert np.all(radial_deadzone([0.1, 0.05], 0.15) == 0)
    just_out = radial_deadzone([0.151, 0.0], 0.15)
    assert 0 < just_out[0] < 0.01  # starts smoothly, no jump to 0.15
    full = radial_deadzone([1.0, 0.0], 0.15)
    assert full[0] == pytest.approx(1.0)
    diag = radial_deadzone([0.6, 0.6], 0.15)  # direction kept
    assert diag[0] == pytest.approx(diag[1]) and np.linalg.norm(diag) <= 1.0


def test_screen_mapping_up_is_away_for_a_top_down_camera():
    # task plane = world xy; camera behind the plane looking along +y, tilted down
    e = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    right = np.array([1.0, 0, 0])
    up = np.array([0, 0.6, 0.8])  # screen-up has a component pointing away (+y)
    m = screen_mapping(e, right, up)
    np.testing.assert_allclose(m @ [0, 1], [0, 1], atol=1e-9)   # stick up -> +y (away)
    np.testing.assert_allclose(m @ [1, 0], [1, 0], atol=1e-9)   # stick right -> +x
    with pytest.raises(ValueError, match="edge-on"):
        screen_mapping(e, right, np.array([0, 0, 1.0]))


def test_screen_mapping_for_a_rotated_view():
    e = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    # camera looking along -x: screen right is +y, screen up (away) is -x
    m = screen_mapping(e, np.array([0, 1.0, 0]), np.array([-0.7, 0, 0.7]))
    np.testing.assert_allclose(m @ [0, 1], [-1, 0], atol=1e-9)
    np.testing.assert_allclose(m @ [1, 0], [0, 1], atol=1e-9)


def test_channel_drops_out_of_order_and_goes_stale():
    clock = FakeClock()
    ch = InputChannel(deadzone=0.0, stale_ms=250, clock=clock)
    assert ch.latest().stale and np.all(ch.latest().u == 0)
    assert ch.submit(msg(5, axes=(0.5, 0.0)))
    assert not ch.submit(msg(4, axes=(-1.0, 0.0)))   # older
    assert not ch.submit(msg(5, axes=(-1.0, 0.0)))   # duplicate
    assert ch.stats.out_of_order == 2
    s = ch.latest()
    assert s.u[0] == pytest.approx(0.5) and not s.stale
    clock.t += 0.2
    assert ch.latest().u[0] == pytest.approx(0.5)
    clock.t += 0.06   # 260 ms since the last message
    s = ch.latest()
    assert s.stale and np.all(s.u == 0) and s.age_ms == pytest.approx(260)


def test_channel_zero_when_page_loses_focus_and_counts_a_presses():
    ch = InputChannel(deadzone=0.0, clock=FakeClock())
    ch.submit(msg(1, axes=(1.0, 0.0), a=True))
    ch.submit(msg(2, axes=(1.0, 0.0), a=True))   # held: not a new press
    ch.submit(msg(3, axes=(1.0, 0.0), a=False))
    ch.submit(msg(4, axes=(1.0, 0.0), a=True, focused=False))
    assert ch.take_a_presses() == 2 and ch.take_a_presses() == 0
    assert np.all(ch.latest().u == 0)


def test_channel_rejects_other_owners():
    ch = InputChannel(clock=FakeClock())
    me, other = object(), object()
    ch.reset(owner=me)
    assert ch.submit(msg(1, axes=(1.0, 0)), owner=me)
    assert not ch.submit(msg(2, axes=(-1.0, 0)), owner=other)
    assert ch.stats.not_controller == 1 and ch.latest().seq == 1


def test_channel_applies_mapping_and_sensitivity():
    ch = InputChannel(mapping=np.array([[0.0, -1.0], [1.0, 0.0]]), deadzone=0.0,
                      sensitivity=0.5, clock=FakeClock())
    ch.submit(msg(1, axes=(1.0, 0.0)))
    np.testing.assert_allclose(ch.latest().u, [0.0, 0.5])


junk = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=8), c, max_size=6),
    max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.one_of(junk, st.binary(max_size=200), st.text(max_size=200),
                 st.fixed_dictionaries({"seq": junk, "t": junk, "axes": junk, "a": junk,
                                        "source": junk, "focused": junk})))
def test_fuzz_never_raises_and_output_stays_bounded(raw):
    ch = InputChannel(clock=FakeClock())
    ch.submit(raw)
    s = ch.latest()
    assert s.u.shape == (2,) and np.all(np.abs(s.u) <= 1.0) and np.all(np.isfinite(s.u))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=2, max_size=4),
       st.integers(0, 2**40))
def test_fuzz_valid_shapes_always_accepted_and_clamped(axes, seq):
    ch = InputChannel(deadzone=0.0, clock=FakeClock())
    assert ch.submit({"seq": seq, "t": 1.0, "axes": axes})
    s = ch.latest()
    assert all(-1.0 <= v <= 1.0 for v in s.raw)
    assert np.all(np.abs(s.u) <= 1.0) and not math.isnan(s.u.sum())
