"""The one output writer rule of the tools: results go to a new folder, never over old ones.

Every tool that writes files (``his_fvi_analyze``, ``his_drop_report``, ``his_lqr_design``,
and the ``fvi_sweep`` node's run folders through
:func:`~his_control.analysis.fvi_report.write_results`) asks :func:`plan_output_dir` for
its folder *before* it does any work, so a refused input or a refused folder writes nothing,
and calls :func:`make_output_dir` only when it has something to write:

- a folder that exists and holds anything is never written into: asked for by name
  (``--out``) it is refused; a tool's default folder is replaced by the first free
  ``<name>_2``, ``<name>_3``, ... beside it;
- a path that is a file, or under a file, is refused;
- an empty existing folder is used as it is.
"""
from __future__ import annotations

from pathlib import Path

from his_control.core.errors import HisControlError


class OutputDirError(HisControlError):
    """The output folder cannot be used; the message says which and why (one line)."""


def _holds_something(path: Path) -> bool:
    try:
        return any(path.iterdir())
    except OSError as exc:
        raise OutputDirError(f'output folder {path}: {exc.strerror}') from None


def plan_output_dir(path: str | Path, default: bool = False) -> Path:
    """The folder to write into, checked, nothing created (module doc); OutputDirError.

    ``default``: the path is the tool's default rather than one the user named, so an
    occupied one is replaced by a free sibling instead of being refused.
    """
    path = Path(path)
    for parent in [path, *path.parents]:
        if parent.exists() and not parent.is_dir():
            raise OutputDirError(f'output folder {path}: {parent} is a file, not a folder')
    if path.is_dir() and _holds_something(path):
        if not default:
            raise OutputDirError(f'output folder {path} already holds results: name a new '
                                 'folder (results are never overwritten)')
        n = 2
        while True:
            candidate = path.with_name(f'{path.name}_{n}')
            if not candidate.exists():
                return candidate
            n += 1
    return path


def make_output_dir(path: str | Path) -> Path:
    """Create ``path`` (and its parents) for writing; refuse one that holds anything."""
    path = Path(path)
    plan_output_dir(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputDirError(f'cannot create output folder {path}: '
                             f'{exc.strerror or type(exc).__name__}') from None
    return path
