"""The records of the running rgiwm graphs of this user on this machine. No ROS import.

While a run that drives wheels (``rgiwm_launch lab`` and ``car``: a CAN bridge) is on, its
launcher keeps one JSON file in the run directory: the run's name, its ROS domain, the launcher's
PID (a process inside the run's network namespace) and the PID of each graph process, the
network and user namespaces it runs in (``/proc/<pid>/ns/net``, ``.../user``), and the start
time of the launcher's process (``/proc/<pid>/stat``, field 22). It removes the file when the
run ends. ``estop`` reads them to reach every run (rgiwm_can_bridge.estop).

A record is never trusted: it is live only while the process it names exists, started at the
recorded time (a PID reused by another process has another start time) and is still in the
recorded network namespace. Anything else is stale (a launcher killed with SIGKILL leaves its
file behind) and ignored.

The run directory: ``$RGIWM_RUN_DIR`` (the tests point it elsewhere), else
``$XDG_RUNTIME_DIR/rgiwm/runs``, else ``/tmp/rgiwm-runs-<uid>``, the uid being this user's in the
machine's first user namespace (a launcher in an unprivileged user namespace is uid 0 there,
``/proc/self/uid_map`` maps it back), so that a shell outside finds it. It is created 0700; a
directory that is not this user's or that others can write is refused (its records could send
the stop to the wrong place, or hide a run).
"""

from __future__ import annotations

import dataclasses
import json
import os
import stat
import time
from pathlib import Path

__all__ = ['RunRecord', 'RunDirError', 'run_dir', 'outer_uid', 'ns_id', 'process_start',
           'write_record', 'remove_record', 'live_runs']

FORMAT = 'rgiwm-run 1'


class RunDirError(RuntimeError):
    """The run directory cannot be used (not ours, writable by others)."""


def outer_uid() -> int:
    """This process's uid as the machine's first user namespace sees it (via uid_map)."""
    uid = os.getuid()
    try:
        for line in Path('/proc/self/uid_map').read_text().splitlines():
            inside, outside, count = (int(x) for x in line.split())
            if inside <= uid < inside + count:
                return outside + uid - inside
    except (OSError, ValueError):
        pass
    return uid


def run_dir() -> Path:
    """The run directory (see the module doc; not created here)."""
    env = os.environ.get('RGIWM_RUN_DIR')
    if env:
        return Path(env)
    xdg = os.environ.get('XDG_RUNTIME_DIR')
    if xdg and Path(xdg).is_dir():
        return Path(xdg) / 'rgiwm' / 'runs'
    return Path(f'/tmp/rgiwm-runs-{outer_uid()}')


def _checked(directory: Path, create: bool) -> Path:
    if create:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = os.stat(directory)
    if not stat.S_ISDIR(st.st_mode):
        raise RunDirError(f'{directory} is not a directory')
    if st.st_uid != os.getuid():
        raise RunDirError(f'run directory {directory} is owned by uid {st.st_uid}, not this '
                          'user: refused')
    if st.st_mode & 0o022:
        raise RunDirError(f'run directory {directory} is writable by others (mode '
                          f'{stat.S_IMODE(st.st_mode):o}): refused')
    return directory


def ns_id(pid: int | str, kind: str) -> str:
    """``net:[4026531840]``: the namespace of ``kind`` of process ``pid`` ('' if unreadable)."""
    try:
        return os.readlink(f'/proc/{pid}/ns/{kind}')
    except OSError:
        return ''


def process_start(pid: int | str) -> str:
    """The start time of process ``pid`` (clock ticks since boot, /proc/<pid>/stat field 22),
    '' when there is no such process."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
        return text[text.rindex(')') + 2:].split()[19]
    except (OSError, ValueError, IndexError):
        return ''


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """One running graph (see the module doc)."""

    name: str
    domain_id: int
    pid: int
    pid_start: str
    netns: str
    userns: str
    backend: str = ''
    method: str = ''
    #: (process name, PID) of each process of the graph started so far
    processes: tuple[tuple[str, int], ...] = ()
    started_wall_ns: int = 0
    path: Path | None = None

    def live(self) -> bool:
        """The process exists, is the one recorded (start time) and still in the namespace."""
        return bool(self.pid_start) and process_start(self.pid) == self.pid_start and \
            ns_id(self.pid, 'net') == self.netns


def write_record(name: str, domain_id: int, backend: str, method: str,
                 processes: tuple[tuple[str, int], ...] = (),
                 directory: Path | None = None) -> Path:
    """Write (or rewrite, with the processes started so far) this process's record; its
    path."""
    d = _checked(directory or run_dir(), create=True)
    pid = os.getpid()
    doc = {'format': FORMAT, 'name': name, 'domain_id': int(domain_id), 'pid': pid,
           'pid_start': process_start(pid), 'netns': ns_id(pid, 'net'),
           'userns': ns_id(pid, 'user'), 'backend': backend, 'method': method,
           'processes': [[str(n), int(p)] for n, p in processes],
           'started_wall_ns': time.time_ns()}
    path = d / f'run-{pid}.json'
    tmp = d / f'.run-{pid}.json.tmp'
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (json.dumps(doc) + '\n').encode('utf-8'))
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path


def remove_record(path: Path) -> None:
    """Remove a record (the run's end); nothing when it is gone already."""
    try:
        Path(path).unlink()
    except FileNotFoundError:
        pass


def _parse(path: Path) -> RunRecord | None:
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid():
            return None
        doc = json.loads(path.read_text(encoding='utf-8'))
        if not isinstance(doc, dict) or doc.get('format') != FORMAT:
            return None
        return RunRecord(name=str(doc['name']), domain_id=int(doc['domain_id']),
                         pid=int(doc['pid']), pid_start=str(doc['pid_start']),
                         netns=str(doc['netns']), userns=str(doc['userns']),
                         backend=str(doc.get('backend', '')), method=str(doc.get('method', '')),
                         processes=tuple((str(n), int(p))
                                         for n, p in doc.get('processes', ())),
                         started_wall_ns=int(doc.get('started_wall_ns', 0)), path=path)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def live_runs(directory: Path | None = None) -> tuple[list[RunRecord], int]:
    """(the live runs, oldest first; how many records were stale or unreadable and ignored).
    A missing directory has none."""
    d = directory or run_dir()
    if not d.exists():
        return [], 0
    _checked(d, create=False)
    runs, stale = [], 0
    for path in sorted(d.glob('run-*.json')):
        rec = _parse(path)
        if rec is None or not rec.live():
            stale += 1
            continue
        runs.append(rec)
    runs.sort(key=lambda r: (r.started_wall_ns, r.pid))
    return runs, stale
