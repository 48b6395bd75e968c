"""What ``live_view`` serves: its parameters, the topic selection and the per-topic throttle.

Pure: no ROS, no foxglove import; times are integer nanoseconds given by the caller (the node
passes each message's source timestamp: the throttle protects a network link, which runs in
real time, whatever clock the graph runs on).

Topics are chosen as the recorder chooses them (``topics``, comma-separated, relative names
resolved by the node; ``topic_regex`` on full names; less ``exclude_regex``; hidden topics only
when named). Each topic may be throttled: ``max_rate_hz`` for all, ``rate_limits`` for some
(``roll/estimate:20, sim/truth:10``); 0 passes every message.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from his_control.core.errors import ConfigError
from his_control.core.params import Params, param
from his_control.core.units import NS
from his_control.recording.params import check_regex, split_list

#: The topics the shipped layout (config/foxglove/his_control_layout.json) shows.
DEFAULT_TOPICS = ('roll/measured,roll/estimate,actuator/state,actuator/speed_cmd,'
                  'his/pressure/p1,his/pressure/p2,disturbance/roll_moment,'
                  'disturbance/measured,sim/truth,fvi/progress,/diagnostics')


def parse_rate_limits(text: str) -> dict[str, float]:
    """``topic:Hz, topic2:Hz`` -> {topic: Hz}; ConfigError on a malformed item.

    A rate is a finite number >= 0 (0: no limit); a topic named twice is refused.
    """
    out: dict[str, float] = {}
    for item in split_list(text):
        topic, sep, rate = item.rpartition(':')
        topic = topic.strip()
        if not sep or not topic:
            raise ConfigError(f'rate_limits item {item!r}: expected topic:Hz')
        try:
            hz = float(rate)
        except ValueError:
            raise ConfigError(f'rate_limits item {item!r}: {rate.strip()!r} is not a '
                              'number') from None
        if not math.isfinite(hz) or hz < 0.0:
            raise ConfigError(f'rate_limits item {item!r}: the rate must be a finite '
                              'number >= 0 (Hz; 0: every message)')
        if topic in out:
            raise ConfigError(f'rate_limits: {topic} is named twice')
        out[topic] = hz
    return out


@dataclass(frozen=True)
class LiveViewParams(Params):
    """What ``live_view`` serves to Foxglove / Lichtblick, where, and what clients may do."""

    topics: str = param(DEFAULT_TOPICS, 'comma-separated topic names to serve (relative names '
                        'resolve in the node\'s namespace)')
    topic_regex: str = param('', 'also serve topics whose full name matches this regular '
                             'expression (re.fullmatch)')
    exclude_regex: str = param('', 'never serve topics whose full name matches this')
    max_rate_hz: float = param(0.0, 'forward at most this many messages a second per topic '
                               '(0: every message); rate_limits overrides it per topic',
                               lo=0.0, hi=1e6)
    rate_limits: str = param('', 'per-topic limits, comma-separated topic:Hz (relative names '
                             'resolve in the node\'s namespace; 0: every message)')
    host: str = param('127.0.0.1', 'address the WebSocket server binds to (0.0.0.0: every '
                      'interface; only on a trusted network)', read_only=True)
    port: int = param(8765, 'TCP port of the WebSocket server (0: any free port, logged)',
                      lo=0, hi=65535, read_only=True)
    server_name: str = param('his_control', 'name the server gives clients', read_only=True)
    allow_client_publish: bool = param(False, 'let clients publish on ROS topics (Foxglove\'s '
                                       'publish panel); off: refused by the server',
                                       read_only=True)
    client_publish_topics: str = param('', 'with allow_client_publish: the only topics clients '
                                       'may publish on (comma-separated; empty: none)',
                                       read_only=True)
    allow_parameters: bool = param(False, 'let clients read and set this node\'s parameters '
                                   '(Foxglove\'s parameters panel); off: refused by the server',
                                   read_only=True)
    discovery_period_s: float = param(1.0, 'look for new topics this often', lo=0.05,
                                      hi=3600.0, read_only=True)
    poll_rate_hz: float = param(50.0, 'take the subscriptions\' queues this often (the '
                                'executor never wakes for a single message): the view lags '
                                'by at most one period', lo=1.0, hi=1000.0, read_only=True)
    qos_depth: int = param(50, 'subscription queue depth (KEEP_LAST): at least a poll '
                           'period\'s messages; a slow view drops the oldest, the graph '
                           'never waits for it', lo=1, hi=10000, read_only=True)
    best_effort: bool = param(True, 'subscribe best effort: no acknowledgements, so the '
                              'publishers do the least work for the view; a lost message is '
                              'not resent (latched topics are taken reliable)',
                              read_only=True)
    nice: int = param(10, 'raise the process\'s niceness by this much at start (0: as '
                      'started; the executable only): the view yields the CPU to the loop',
                      lo=0, hi=19, read_only=True)
    message_backlog: int = param(256, 'messages queued per client before the oldest is '
                                 'dropped (a slow link)', lo=1, hi=1 << 20, read_only=True)

    def check(self) -> None:
        check_regex('topic_regex', self.topic_regex)
        check_regex('exclude_regex', self.exclude_regex)
        parse_rate_limits(self.rate_limits)
        if not (self.topic_list or self.topic_regex):
            raise ConfigError('nothing to serve: set topics or topic_regex')
        if self.client_publish_topics and not self.allow_client_publish:
            raise ConfigError('client_publish_topics is set but allow_client_publish is '
                              'false: enable it too, or leave the list empty')

    @property
    def topic_list(self) -> list[str]:
        """The ``topics`` parameter as a list."""
        return split_list(self.topics)

    @property
    def publish_list(self) -> list[str]:
        """The ``client_publish_topics`` parameter as a list."""
        return split_list(self.client_publish_topics)


def selected(topic: str, named: set[str], topic_regex: str, exclude_regex: str) -> bool:
    """True if the full name ``topic`` is to be served.

    ``named``: the ``topics`` list resolved to full names. Hidden topics (a part starting with
    ``_``) only when named; ``exclude_regex`` wins over everything.
    """
    if exclude_regex and re.fullmatch(exclude_regex, topic):
        return False
    if topic in named:
        return True
    if any(part.startswith('_') for part in topic.split('/')):
        return False
    return bool(topic_regex and re.fullmatch(topic_regex, topic))


class Throttle:
    """At most ``max_hz`` messages a second (0: all), decided on each message's time (ns).

    The node gives the publisher's source timestamp (so a backlog taken late, after the view
    was starved of CPU, does not pass as a burst), or its own clock where the middleware gives
    none. A message passes when its time is at or after the next due time; the due time then
    moves on by one period from the previous one (so jitter does not lower the mean rate)
    unless that is already past by a whole period (a pause: no burst to catch up afterwards).
    A time before the last message passed (the publisher's clock stepped back, or another
    publisher's clock) starts afresh instead of holding every message back until it catches
    up. Counts what it passed and what it dropped.
    """

    __slots__ = ('period_ns', 'next_ns', 'passed', 'dropped')

    def __init__(self, max_hz: float) -> None:
        if not math.isfinite(max_hz) or max_hz < 0.0:
            raise ConfigError(f'throttle rate {max_hz!r}: must be a finite number >= 0 Hz')
        self.period_ns = int(round(NS / max_hz)) if max_hz > 0.0 else 0
        self.next_ns: int | None = None
        self.passed = 0
        self.dropped = 0

    def admit(self, t_ns: int) -> bool:
        """True if a message arriving at ``t_ns`` is to be forwarded (counted either way)."""
        nxt = self.next_ns
        if self.period_ns and nxt is not None and t_ns >= nxt - self.period_ns:
            if t_ns < nxt:
                self.dropped += 1
                return False
            nxt += self.period_ns
            self.next_ns = nxt if nxt > t_ns else t_ns + self.period_ns
        elif self.period_ns:
            self.next_ns = t_ns + self.period_ns
        self.passed += 1
        return True


def topic_rate(topic: str, limits: dict[str, float], default_hz: float) -> float:
    """The limit of the full name ``topic``: its entry in ``limits`` (full names) or the
    default."""
    return limits.get(topic, default_hz)
