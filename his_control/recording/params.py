"""Parameters of the recorder (``mcap_recorder``) and the player (``bag_player``) nodes.

List-valued settings (topic names, remappings) are comma-separated strings: the project's
parameter binding declares lists as double arrays only, and a string reads the same in YAML and
on the command line (``-p topics:=sim/truth,actuator/state``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from his_control.core.errors import ConfigError
from his_control.core.params import Params, param

COMPRESSIONS = ('zstd', 'lz4', 'none')


def split_list(text: str) -> list[str]:
    """Items of a comma-separated list, stripped, empties dropped."""
    return [item.strip() for item in text.split(',') if item.strip()]


def check_regex(name: str, pattern: str) -> None:
    """ConfigError naming ``name`` unless ``pattern`` is a regular expression."""
    try:
        re.compile(pattern)
    except re.error as exc:
        raise ConfigError(f'{name}={pattern!r}: not a regular expression ({exc})') from None


def parse_remaps(text: str) -> dict[str, str]:
    """``old:=new,old2:=new2`` -> {old: new}; ConfigError on a malformed item."""
    out: dict[str, str] = {}
    for item in split_list(text):
        old, sep, new = item.partition(':=')
        if not sep or not old.strip() or not new.strip():
            raise ConfigError(f'remap {item!r}: expected old:=new')
        out[old.strip()] = new.strip()
    return out


@dataclass(frozen=True)
class RecorderParams(Params):
    """What ``mcap_recorder`` records, where, and how the files are cut and compressed."""

    topics: str = param('', 'comma-separated topic names to record (relative names resolve '
                        'in the recorder\'s namespace)')
    topic_regex: str = param('', 'also record topics whose full name matches this regular '
                             'expression (re.fullmatch)')
    all_topics: bool = param(False, 'record every topic found (hidden ones excepted)')
    exclude_regex: str = param('', 'never record topics whose full name matches this')
    output: str = param('', 'bag folder; empty: bags/<UTC timestamp> in the working folder',
                        read_only=True)
    max_file_size_mb: float = param(0.0, 'start a new .mcap file past this size (MB, '
                                    '10^6 bytes); 0: no size split', lo=0.0, hi=1e6,
                                    read_only=True)
    max_file_duration_s: float = param(0.0, 'start a new .mcap file after this much recorded '
                                       'time; 0: no time split', lo=0.0, hi=1e7, read_only=True)
    compression: str = param('zstd', 'chunk compression', choices=COMPRESSIONS, read_only=True)
    chunk_size_kib: int = param(1024, 'chunks are written when they reach this size (KiB)',
                                lo=1, hi=1 << 20, read_only=True)
    chunk_interval_s: float = param(1.0, 'a chunk is written at the latest this long after its '
                                    'first message: bounds what a killed recorder loses',
                                    lo=0.01, hi=3600.0, read_only=True)
    description: str = param('', 'free text stored in the bag (what was run and why)')
    discovery_period_s: float = param(1.0, 'look for new topics (and nodes) this often',
                                      lo=0.05, hi=3600.0, read_only=True)
    qos_depth: int = param(1000, 'subscription queue depth (KEEP_LAST)', lo=1, hi=1 << 20,
                           read_only=True)
    record_node_parameters: bool = param(True, 'store the parameters of the running nodes in '
                                         'the bag', read_only=True)
    parameter_timeout_s: float = param(2.0, 'give up on a node\'s parameters after this long',
                                       lo=0.1, hi=60.0, read_only=True)
    model_files: str = param('', 'comma-separated model files to store in the bag, besides '
                             'those named by running nodes\' model_file parameters')

    def check(self) -> None:
        check_regex('topic_regex', self.topic_regex)
        check_regex('exclude_regex', self.exclude_regex)

    @property
    def selects_something(self) -> bool:
        """True when topics, topic_regex or all_topics asks for at least one topic."""
        return bool(self.topic_list or self.topic_regex or self.all_topics)

    @property
    def topic_list(self) -> list[str]:
        """The ``topics`` parameter as a list."""
        return split_list(self.topics)


@dataclass(frozen=True)
class PlayerParams(Params):
    """What ``bag_player`` replays, how fast, and under which names."""

    bag: str = param('', 'bag folder or .mcap file to replay', read_only=True)
    rate: float = param(1.0, 'playback speed: bag seconds per wall second', lo=0.01,
                        hi=1000.0, read_only=True)
    start_offset_s: float = param(0.0, 'start this far into the bag (s from its first '
                                  'message)', lo=0.0, hi=1e7, read_only=True)
    duration_s: float = param(0.0, 'replay this much bag time from the start offset; 0: to '
                              'the end', lo=0.0, hi=1e7, read_only=True)
    loop: bool = param(False, 'start again at the end', read_only=True)
    topics: str = param('', 'comma-separated topics to replay; empty: all', read_only=True)
    exclude_regex: str = param('', 'do not replay topics whose name matches this',
                               read_only=True)
    remap: str = param('', 'comma-separated old:=new topic renames', read_only=True)
    publish_clock: bool = param(True, 'publish /clock with the bag\'s time (for nodes with '
                                'use_sim_time); a recorded /clock is then not replayed',
                                read_only=True)
    clock_rate_hz: float = param(100.0, '/clock publication rate (wall time)', lo=1.0,
                                 hi=10000.0, read_only=True)
    delay_s: float = param(0.5, 'wall time between creating the publishers and the first '
                           'message (lets subscribers connect)', lo=0.0, hi=60.0,
                           read_only=True)
    wait_for_subscribers: int = param(0, 'after delay_s, start only once every replayed '
                                      'topic has this many subscribers (30 s at most)',
                                      lo=0, hi=1000, read_only=True)
    qos_depth: int = param(100, 'publisher queue depth', lo=1, hi=1 << 20, read_only=True)
    exit_at_end: bool = param(True, 'stop the node at the end of the bag (without loop)',
                              read_only=True)

    def check(self) -> None:
        check_regex('exclude_regex', self.exclude_regex)
        parse_remaps(self.remap)

    @property
    def topic_list(self) -> list[str]:
        """The ``topics`` parameter as a list."""
        return split_list(self.topics)
