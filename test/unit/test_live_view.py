"""live_view's pure parts: its parameters, the topic selection and the per-topic throttle."""
from __future__ import annotations

import numpy as np
import pytest

from his_control.core.errors import ConfigError
from his_control.core.params import load_node_yaml
from his_control.recording.live_view import (LiveViewParams, Throttle, parse_rate_limits,
                                             selected)
from his_control.resources import config_path

MS = 1_000_000


def test_rate_limits_parse_and_refuse_with_the_reason() -> None:
    assert parse_rate_limits('') == {}
    assert parse_rate_limits(' roll/estimate:20, /sim/truth : 2.5 ,') == \
        {'roll/estimate': 20.0, '/sim/truth': 2.5}
    for bad, why in (('roll/estimate', 'expected topic:Hz'), (':5', 'expected topic:Hz'),
                     ('a:fast', "'fast' is not a number"), ('a:-1', 'finite number >= 0'),
                     ('a:nan', 'finite number >= 0'), ('a:1,a:2', 'named twice')):
        with pytest.raises(ConfigError, match=why):
            parse_rate_limits(bad)


def test_params_refuse_what_cannot_work() -> None:
    with pytest.raises(ConfigError, match='nothing to serve'):
        LiveViewParams(topics='')
    with pytest.raises(ConfigError, match='not a regular expression'):
        LiveViewParams(topic_regex='(')
    with pytest.raises(ConfigError, match='rate_limits'):
        LiveViewParams(rate_limits='x:y')
    with pytest.raises(ConfigError, match='allow_client_publish is false'):
        LiveViewParams(client_publish_topics='operator/note')
    p = LiveViewParams()
    assert (p.host, p.allow_client_publish, p.allow_parameters) == ('127.0.0.1', False, False)


def test_the_shipped_config_loads_and_matches_the_defaults_safety() -> None:
    values = load_node_yaml(config_path('live_view.yaml'), 'live_view')
    p = LiveViewParams(**values)
    assert p.host == '127.0.0.1'
    assert not p.allow_client_publish and not p.allow_parameters
    assert set(p.topic_list) == set(LiveViewParams().topic_list)
    parse_rate_limits(p.rate_limits)


def test_selection_by_name_regex_exclude_and_hidden() -> None:
    named = {'/roll/estimate', '/_hidden/named'}
    assert selected('/roll/estimate', named, '', '')
    assert not selected('/roll/measured', named, '', '')
    assert selected('/roll/measured', named, r'/roll/.*', '')
    assert not selected('/roll/measured', named, r'/roll/.*', r'.*measured')
    assert not selected('/roll/estimate', named, '', r'/roll/estimate')   # exclude wins
    assert not selected('/_private/x', named, r'.*', '')                   # hidden
    assert selected('/_hidden/named', named, '', '')                       # unless named


def test_throttle_passes_everything_at_zero() -> None:
    t = Throttle(0.0)
    assert all(t.admit(i * 5 * MS) for i in range(1000))
    assert (t.passed, t.dropped) == (1000, 0)


def test_throttle_exact_rate_on_a_regular_stream() -> None:
    """200 Hz in, 50 Hz allowed: every 4th message, exactly, over 10 s."""
    t = Throttle(50.0)
    admitted = [i for i in range(2000) if t.admit(i * 5 * MS)]
    assert admitted == list(range(0, 2000, 4))
    assert (t.passed, t.dropped) == (500, 1500)


def test_throttle_keeps_the_mean_rate_under_jitter_and_never_bursts_after_a_pause() -> None:
    rng = np.random.default_rng(18)
    t = Throttle(20.0)
    arrivals = np.cumsum(rng.uniform(2.0, 8.0, 4000)) * MS        # about 200 Hz, jittered
    arrivals = arrivals.astype(np.int64)
    passed = [int(a) for a in arrivals if t.admit(int(a))]
    span_s = (passed[-1] - passed[0]) / 1e9
    rate = (len(passed) - 1) / span_s
    assert 19.0 < rate <= 20.0 + 1e-9, rate
    gaps = np.diff(passed) / MS
    assert gaps.min() >= 50.0 - 8.0, 'no two messages closer than a period less one arrival'
    # A pause of 2 s: afterwards one message passes, then the rate again (no catch-up burst).
    last = passed[-1] + 2000 * MS
    after = [last + k * 5 * MS for k in range(100)]
    got = [a for a in after if t.admit(a)]
    assert np.diff(got).min() >= 50 * MS


def test_throttle_refuses_a_bad_rate() -> None:
    for bad in (-1.0, float('inf'), float('nan')):
        with pytest.raises(ConfigError):
            Throttle(bad)


def test_throttle_starts_afresh_when_time_steps_back() -> None:
    """A publisher's clock stepped back 10 s: the next message passes and the rate goes on,
    instead of every message being held back for 10 s."""
    t = Throttle(10.0)
    assert t.admit(100_000 * MS) and not t.admit(100_050 * MS)
    assert t.admit(90_000 * MS)
    assert not t.admit(90_050 * MS)
    assert t.admit(90_100 * MS)
