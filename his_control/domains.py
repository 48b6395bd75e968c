"""Claim a ROS domain id that no other his_control process on this machine is using.

Each claim holds an exclusive ``flock`` on ``<lock dir>/domain_<id>.lock`` for as long as the
claim lives (the lock dies with the process, so a crashed run frees its id). Tests, the
experiment and benchmarks claim through here, so parallel runs never hear each other.
Ids 1..230: Fast DDS's default port mapping (7400 + 250 * id) stays below 65535.
"""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

FIRST_ID = 1
LAST_ID = 230


class DomainClaim:
    """A claimed domain id; ``release()`` (or garbage collection) gives it back."""

    def __init__(self, domain_id: int, fd: int) -> None:
        self.domain_id = domain_id
        self._fd: int | None = fd

    def release(self) -> None:
        """Give the id back."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DomainClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def lock_dir() -> Path:
    """Where the lock files live (``$HIS_CONTROL_LOCK_DIR`` or the temp folder)."""
    path = Path(os.environ.get('HIS_CONTROL_LOCK_DIR',
                               Path(tempfile.gettempdir()) / 'his_control_domains'))
    path.mkdir(parents=True, exist_ok=True)
    return path


class _Rotation:
    """This process's order of the ids (shuffled by pid, so that processes start apart) and
    how far its claims have gone through it.

    A process that claims one domain after another (a test session) does not get the same
    id back until it has gone round, so what a finished claim left on its domain (a
    participant whose lease has not ended, a killed node's endpoints, a ros2 daemon) is not
    heard by the next claim. A fixed first choice did that: every test of a serial run got
    the same domain."""

    def __init__(self) -> None:
        self.pid = -1
        self.order: list[int] = []
        self.cursor = 0

    def ids(self) -> list[int]:
        """Every id, starting after the last one claimed."""
        if self.pid != os.getpid():                  # first use, or a forked child
            self.pid = os.getpid()
            self.order = list(range(FIRST_ID, LAST_ID + 1))
            random.Random(self.pid).shuffle(self.order)
            self.cursor = 0
        return self.order[self.cursor:] + self.order[:self.cursor]

    def claimed(self, domain_id: int) -> None:
        self.cursor = (self.order.index(domain_id) + 1) % len(self.order)


_ROTATION = _Rotation()


def claim_domain(preferred: int | None = None) -> DomainClaim:
    """Claim ``preferred`` if free, else the next free id in this process's rotation (see
    :class:`_Rotation`); RuntimeError if none."""
    ids = _ROTATION.ids()
    if preferred is not None:
        ids.remove(preferred) if preferred in ids else None
        ids.insert(0, preferred)
    folder = lock_dir()
    for domain_id in ids:
        fd = os.open(folder / f'domain_{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        if domain_id != preferred:
            _ROTATION.claimed(domain_id)
        return DomainClaim(domain_id, fd)
    raise RuntimeError(f'no free ROS domain id in {FIRST_ID}..{LAST_ID}')
