"""The one bounded YAML loader for every YAML file or text the package reads.

``yaml.safe_load`` refuses arbitrary objects but not documents built to exhaust the reader:
aliases that expand a few lines into a billion nodes ("billion laughs"), nesting deep enough
to overflow the stack (a RecursionError), or files so large that parsing them takes minutes.
:func:`load_yaml_file` and :func:`load_yaml_text` check the size before parsing and count, while
composing, the nesting depth and the number of nodes the document expands to (every alias use
counts the whole subtree it stands for), and stop at the first limit crossed.

Every refusal is a :class:`YamlError` whose message is one line and never echoes the document:
it says which limit, or the parser's own reason (line and column, with quoted fragments cut
short). The message does not name the file: callers say what it is (``cannot read model file
PATH: ...``).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.events import AliasEvent, MappingStartEvent, ScalarEvent, SequenceStartEvent
from yaml.nodes import MappingNode, Node, SequenceNode

from his_control.core.errors import ConfigError

#: Largest file or text read, bytes (a model or parameter file is a few kB, a bag's
#: metadata.yaml tens of kB; parsing 1 MB takes about 2 s).
MAX_BYTES = 1_000_000
#: Most nodes a document may expand to, aliases counted with their whole subtree.
MAX_NODES = 200_000
#: Most alias uses in a document (the package's own files use none).
MAX_ALIASES = 1_000
#: Deepest nesting of sequences and mappings (the package's files nest 4 deep).
MAX_DEPTH = 64
#: Longest quoted fragment of the document kept in a parser message.
_FRAGMENT = 24


class YamlError(ConfigError):
    """A YAML document is refused: unreadable, too large, too deep, too many aliases, or not
    YAML. The message is one line and holds no more than a short fragment of the document."""


def yaml_reason(exc: BaseException) -> str:
    """One line for a YAML or OS error: where (line, column) and what, never the document."""
    if isinstance(exc, YamlError):
        return str(exc)
    if isinstance(exc, OSError):
        return exc.strerror or type(exc).__name__
    mark = getattr(exc, 'problem_mark', None)
    problem = getattr(exc, 'problem', None)
    if problem is None and isinstance(exc, yaml.reader.ReaderError):
        problem = f'not text ({exc.reason} at byte {exc.position})'
    problem = problem or type(exc).__name__
    problem = ' '.join(str(problem).split())
    # The parser quotes tokens of the document (an alias name, a tag): keep them short.
    problem = re.sub(r"'([^']{%d})[^']+'" % _FRAGMENT, r"'\1...'", problem)
    if len(problem) > 160:
        problem = problem[:157] + '...'
    where = f'line {mark.line + 1}, column {mark.column + 1}: ' if mark is not None else ''
    return f'{where}{problem}'


class _LimitExceeded(Exception):
    """Raised inside the composer; turned into YamlError."""


class BoundedSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that counts, while composing, depth, expanded nodes and aliases.

    The counting happens before any Python object is built, so a document that would expand
    to a billion nodes is refused after composing at most ``max_nodes`` of them.
    """

    def __init__(self, stream: str | bytes, max_nodes: int = MAX_NODES,
                 max_aliases: int = MAX_ALIASES, max_depth: int = MAX_DEPTH) -> None:
        super().__init__(stream)
        self._max_nodes = max_nodes
        self._max_aliases = max_aliases
        self._max_depth = max_depth
        self._nodes = 0
        self._aliases = 0
        self._depth = 0
        self._sizes: dict[int, int] = {}   # id(node) -> nodes it expands to

    def _count(self, n: int) -> None:
        self._nodes += n
        if self._nodes > self._max_nodes:
            raise _LimitExceeded(f'expands to more than {self._max_nodes} nodes (aliases '
                                 'counted with everything they stand for)')

    def compose_node(self, parent: Node | None, index: Any) -> Node | None:
        if self.check_event(AliasEvent):
            self._aliases += 1
            if self._aliases > self._max_aliases:
                raise _LimitExceeded(f'more than {self._max_aliases} alias uses')
            event = self.peek_event()
            target = self.anchors.get(event.anchor) if event.anchor is not None else None
            if target is not None:
                self._count(self._sizes.get(id(target), 1))
            return Composer.compose_node(self, parent, index)
        if self.check_event(ScalarEvent):
            self._count(1)
            return Composer.compose_node(self, parent, index)
        nested = self.check_event(SequenceStartEvent, MappingStartEvent)
        if nested:
            self._depth += 1
            if self._depth > self._max_depth:
                raise _LimitExceeded(f'nested deeper than {self._max_depth} levels')
        before = self._nodes
        self._count(1)
        node = Composer.compose_node(self, parent, index)
        if nested:
            self._depth -= 1
        if isinstance(node, (SequenceNode, MappingNode)):
            self._sizes[id(node)] = self._nodes - before
        return node


def load_yaml_text(text: str | bytes, *,
                   max_bytes: int = MAX_BYTES, max_nodes: int = MAX_NODES,
                   max_aliases: int = MAX_ALIASES, max_depth: int = MAX_DEPTH) -> Any:
    """Parse one YAML document within the limits (module doc); YamlError (one line)."""
    size = len(text.encode('utf-8', 'replace') if isinstance(text, str) else text)
    if size > max_bytes:
        raise YamlError(_too_big(size, max_bytes))
    loader: BoundedSafeLoader | None = None
    try:
        loader = BoundedSafeLoader(text, max_nodes, max_aliases, max_depth)
        return loader.get_single_data()
    except _LimitExceeded as exc:
        raise YamlError(f'refused: {exc}') from None
    except yaml.YAMLError as exc:
        raise YamlError(f'not valid YAML: {yaml_reason(exc)}') from None
    except RecursionError:   # a limit above the interpreter's own: still one line
        raise YamlError('refused: nested too deep') from None
    finally:
        if loader is not None:
            loader.dispose()


def load_yaml_file(path: str | Path, *, max_bytes: int = MAX_BYTES, max_nodes: int = MAX_NODES,
                   max_aliases: int = MAX_ALIASES, max_depth: int = MAX_DEPTH) -> Any:
    """Read and parse a YAML file within the limits; the size is checked before reading."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise YamlError(_too_big(size, max_bytes))
        with open(path, 'rb') as f:
            data = f.read(max_bytes + 1)   # a file that grew since stat() is still bounded
    except OSError as exc:
        raise YamlError(yaml_reason(exc)) from None
    return load_yaml_text(data, max_bytes=max_bytes, max_nodes=max_nodes,
                          max_aliases=max_aliases, max_depth=max_depth)


def _too_big(size: int, max_bytes: int) -> str:
    return f'refused: {size} bytes, more than the {max_bytes} a YAML document may hold here'
