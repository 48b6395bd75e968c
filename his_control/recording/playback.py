"""What a bag replay publishes, under which names, and when (pure: the player node's core).

Times: a bag message's log time ``t`` (ns) is published at wall time
``w0 + (t - b0) / rate`` where ``b0`` is the replay's start in bag time (the first message plus
the start offset) and ``w0`` the wall time the replay started.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

from his_control.core.yaml_io import YamlError, load_yaml_text
from his_control.recording.bag_reader import BagMessage


def absolute(topic: str) -> str:
    """``topic`` with one leading slash."""
    return '/' + topic.lstrip('/')


@dataclass(frozen=True)
class PlayItem:
    """One message to publish: output topic, bytes, bag time (ns)."""

    topic: str
    source_topic: str
    data: bytes
    log_time_ns: int


def plan(messages: Sequence[BagMessage], topics: Iterable[str] = (),
         exclude_regex: str = '', remaps: Mapping[str, str] | None = None,
         start_offset_ns: int = 0, skip: Iterable[str] = (),
         duration_ns: int = 0) -> list[PlayItem]:
    """The messages to replay, in log-time order, renamed by ``remaps``.

    ``topics``: only these (empty: all); ``exclude_regex`` (full match) and ``skip`` drop
    topics; ``start_offset_ns`` drops what comes earlier than that after the first message,
    ``duration_ns`` (> 0) what comes later than that after the start.
    """
    include = {absolute(t) for t in topics}
    skipped = {absolute(t) for t in skip}
    exclude = re.compile(exclude_regex) if exclude_regex else None
    renames = {absolute(k): v for k, v in (remaps or {}).items()}
    if not messages:
        return []
    first = min(m.log_time_ns for m in messages)
    out = []
    for m in sorted(messages, key=lambda m: m.log_time_ns):
        name = absolute(m.topic)
        if include and name not in include:
            continue
        if name in skipped or (exclude is not None and exclude.fullmatch(name)):
            continue
        if m.log_time_ns - first < start_offset_ns:
            continue
        if duration_ns > 0 and m.log_time_ns - first - start_offset_ns > duration_ns:
            break
        out.append(PlayItem(renames.get(name, m.topic), m.topic, m.data, m.log_time_ns))
    return out


def wall_target_ns(log_time_ns: int, bag_start_ns: int, wall_start_ns: int,
                   rate: float) -> int:
    """Wall time (ns) at which a message of bag time ``log_time_ns`` is due."""
    return wall_start_ns + int((log_time_ns - bag_start_ns) / rate)


def bag_time_ns(wall_ns: int, bag_start_ns: int, wall_start_ns: int, rate: float) -> int:
    """Bag time (ns) at wall time ``wall_ns`` (the value /clock carries)."""
    return bag_start_ns + int((wall_ns - wall_start_ns) * rate)


def offered_reliability_durability(qos_yaml: str) -> tuple[str, str]:
    """(reliability, durability) names from a channel's ``offered_qos_profiles`` text.

    Reads the metadata-version-9 names and the older integer codes; ('reliable',
    'volatile') when nothing is recorded. Reliable only if every profile is, likewise
    transient local (what the recorder could have matched).
    """
    try:
        profiles: Any = load_yaml_text(qos_yaml) if qos_yaml else []
    except YamlError:
        profiles = []
    if not isinstance(profiles, list) or not profiles:
        return 'reliable', 'volatile'
    rel_codes: dict[object, str] = {1: 'reliable', 2: 'best_effort'}
    dur_codes: dict[object, str] = {1: 'transient_local', 2: 'volatile'}
    rel = [rel_codes.get(p.get('reliability'), p.get('reliability')) for p in profiles
           if isinstance(p, dict)]
    dur = [dur_codes.get(p.get('durability'), p.get('durability')) for p in profiles
           if isinstance(p, dict)]
    reliability = 'reliable' if rel and all(r == 'reliable' for r in rel) else 'best_effort'
    durability = 'transient_local' if dur and all(d == 'transient_local' for d in dur) \
        else 'volatile'
    return reliability, durability
