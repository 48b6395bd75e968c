"""Find the package's installed data (config/, models) without importing ROS.

Search order for a config file: ``$HIS_CONTROL_CONFIG`` (a config folder of the operator's,
e.g. a launch file's ``config_dir``), then config/ of the share folders: ``$HIS_CONTROL_SHARE``;
each prefix of ``$AMENT_PREFIX_PATH`` (a sourced Jazzy
workspace); the interpreter prefix (pip installs ``share/his_control`` there); the source tree
(an editable install or a checkout).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from his_control.core.errors import ConfigError

PACKAGE = 'his_control'


def share_dirs() -> list[Path]:
    """Candidate share folders, most specific first, existing ones only."""
    candidates: list[Path] = []
    env = os.environ.get('HIS_CONTROL_SHARE')
    if env:
        candidates.append(Path(env))
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / PACKAGE)
    candidates.append(Path(sys.prefix) / 'share' / PACKAGE)
    candidates.append(Path(__file__).resolve().parent.parent)
    return [c for c in candidates if (c / 'config').is_dir()]


def config_path(name: str | os.PathLike[str]) -> Path:
    """Resolve a config file: absolute or existing relative paths as given, else config/NAME."""
    path = Path(name)
    if path.is_absolute() or path.exists():
        return path
    folders = [share / 'config' for share in share_dirs()]
    own = os.environ.get('HIS_CONTROL_CONFIG')
    if own:
        folders.insert(0, Path(own))
    for folder in folders:
        candidate = folder / path
        if candidate.exists():
            return candidate
    raise ConfigError(f'config file {name} not found (looked in the working folder and in '
                      f'{", ".join(str(f) for f in folders) or "no share dir"})')
