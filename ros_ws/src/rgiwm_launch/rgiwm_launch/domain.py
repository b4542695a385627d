"""A ROS domain ID per run, allocated under an flock: concurrent runs never share one. No ROS.

Every domain ID of the range ``FIRST..LAST`` (60..101) has a lock file
``<lock dir>/domain-<id>.lock``; a run holds an exclusive ``flock`` on its file for as long as
it lives (the kernel drops the lock when the process ends, however it ends, so a killed run
leaves nothing stale). Allocation takes the first ID whose lock is free. The lock directory is
``$RGIWM_DOMAIN_LOCK_DIR`` or ``/tmp/rgiwm-domains`` (one per machine: every network namespace of
this machine shares /tmp, so runs in different namespaces also get different IDs, which costs
nothing). 0..59 stay for hand-made graphs (scripts/env.sh's default 42) and explicit choices.

An explicit ID (``--domain-id``, ``RGIWM_SIM_DOMAIN_ID``) always wins; its lock is taken when
free, and when another run holds it the run goes ahead with a warning (the foreign-publisher
check then stops whichever run sees the other).
"""

from __future__ import annotations

import errno
import fcntl
import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ['FIRST', 'LAST', 'DomainLease', 'allocate', 'claim', 'lock_dir', 'DomainError']

FIRST = 60
LAST = 101


class DomainError(RuntimeError):
    """No free domain ID."""


@dataclass
class DomainLease:
    """A domain ID and (when held) the open lock file; release() or process end frees it."""

    domain_id: int
    fd: int | None
    #: For an explicit ID whose lock another process holds: that process's pid as written.
    held_by: str = ''

    def release(self) -> None:
        """Drop the lock."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def lock_dir() -> Path:
    """Directory of the lock files (created world-writable with the sticky bit, like /tmp)."""
    path = Path(os.environ.get('RGIWM_DOMAIN_LOCK_DIR', '/tmp/rgiwm-domains'))
    if not path.is_dir():
        path.mkdir(parents=True, exist_ok=True)
        try:
            path.chmod(0o1777)
        except OSError:
            pass
    return path


def _try_lock(directory: Path, domain_id: int) -> tuple[int | None, str]:
    """(fd, '') when the lock on ``domain_id`` was taken; (None, holder pid text) otherwise."""
    path = directory / f'domain-{domain_id}.lock'
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None, '?'
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        holder = ''
        try:
            holder = os.pread(fd, 64, 0).decode('ascii', 'replace').strip()
        except OSError:
            pass
        os.close(fd)
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return None, holder or '?'
        raise
    os.ftruncate(fd, 0)
    os.pwrite(fd, f'{os.getpid()}\n'.encode('ascii'), 0)
    return fd, ''


def allocate(directory: Path | None = None, first: int = FIRST, last: int = LAST) -> DomainLease:
    """The first free domain ID of ``first..last``, locked for this process."""
    directory = directory or lock_dir()
    for domain_id in range(first, last + 1):
        fd, _ = _try_lock(directory, domain_id)
        if fd is not None:
            return DomainLease(domain_id, fd)
    raise DomainError(f'no free ROS domain ID in {first}..{last} (lock files in {directory}): '
                      f'{last - first + 1} runs are going on; give one with --domain-id')


def claim(domain_id: int, directory: Path | None = None) -> DomainLease:
    """An explicit ``domain_id``: locked if free, else returned unlocked with the holder's pid."""
    fd, holder = _try_lock(directory or lock_dir(), domain_id)
    return DomainLease(domain_id, fd, holder)
