"""The persisted emergency stop: one state file per machine and user. No ROS import.

A stop that was engaged stays engaged across a restart of the bridge (a crash, a kill, a new
run): the bridge writes the file when a stop engages and reads it when it starts; only the
reset service removes it. The launcher reads it too before a run, to tell the operator (one
line) and to decide whether it may announce "no stop pending" (docs/can.md, "Emergency stop").

The file: ``<state dir>/emergency_stop-<host>.json``. The state dir is ``$RGIWM_STATE_DIR``
(the tests point it elsewhere), else ``$XDG_STATE_HOME/rgiwm``, else ``~/.local/state/rgiwm``:
per user; the host name in the file name keeps it per machine when the home directory is shared
between machines. Its content is a JSON object ``{"format": FORMAT, "engaged": true,
"since_wall_ns": ..., "host": ..., "by": ...}``.

Reading decides between three answers, and only one of them lets torque come back:

- no file (and a state dir that is ours: owned by this user, not writable by others, or
  missing) -> nothing persisted (``PersistedStop.engaged`` False);
- a file that says ``engaged: true`` in this format -> engaged;
- anything else -> engaged too: a file that is corrupt, unreadable, not a regular file (a
  symlink, a directory), of another format, or a state dir that somebody else could write
  (who could delete the file). A doubt never releases the stop.

Writing is atomic (a temporary file, fsync, rename, fsync of the directory): a crash while
writing leaves the old state or the new one, never a half file (which would read as engaged
anyway).
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import stat
import time
from pathlib import Path

__all__ = ['FORMAT', 'PersistedStop', 'StopStateFile', 'state_dir', 'state_file']

FORMAT = 'rgiwm-emergency-stop 1'


def state_dir() -> Path:
    """The state directory (see the module doc; not created here)."""
    env = os.environ.get('RGIWM_STATE_DIR')
    if env:
        return Path(env)
    xdg = os.environ.get('XDG_STATE_HOME')
    base = Path(xdg) if xdg else Path.home() / '.local' / 'state'
    return base / 'rgiwm'


def state_file(directory: Path | None = None) -> Path:
    """The state file of this machine and user."""
    host = socket.gethostname() or 'localhost'
    safe = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in host)
    return (directory or state_dir()) / f'emergency_stop-{safe}.json'


@dataclasses.dataclass(frozen=True)
class PersistedStop:
    """What the state file says: ``engaged`` and why (one phrase for a log line)."""

    engaged: bool
    detail: str
    #: wall-clock time (ns) the persisted stop engaged, when the file says so
    since_wall_ns: int | None = None


class StopStateFile:
    """Read, write and clear the state file at ``path`` (see the module doc)."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = Path(path) if path is not None else state_file()

    def _dir_problem(self) -> str:
        """Why the state dir cannot be trusted ('' when it can, or does not exist)."""
        try:
            st = os.stat(self.path.parent)
        except FileNotFoundError:
            return ''
        except OSError as err:
            return f'state dir {self.path.parent} unreadable ({err.strerror})'
        if not stat.S_ISDIR(st.st_mode):
            return f'{self.path.parent} is not a directory'
        if st.st_uid != os.getuid():
            return f'state dir {self.path.parent} is owned by uid {st.st_uid}, not this user'
        if st.st_mode & 0o022:
            return (f'state dir {self.path.parent} is writable by others '
                    f'(mode {stat.S_IMODE(st.st_mode):o})')
        return ''

    def read(self) -> PersistedStop:
        """The persisted state (see the module doc): never raises."""
        problem = self._dir_problem()
        if problem:
            return PersistedStop(True, f'{problem}: counted as engaged')
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return PersistedStop(False, f'no stop persisted ({self.path})')
        except OSError as err:
            return PersistedStop(True, f'{self.path} unreadable ({err.strerror}): counted as '
                                       'engaged')
        if not stat.S_ISREG(st.st_mode):
            return PersistedStop(True, f'{self.path} is not a regular file: counted as engaged')
        try:
            doc = json.loads(self.path.read_text(encoding='utf-8'))
        except (OSError, ValueError) as err:
            return PersistedStop(True, f'{self.path} unreadable or corrupt '
                                       f'({type(err).__name__}): counted as engaged')
        if not (isinstance(doc, dict) and doc.get('format') == FORMAT
                and doc.get('engaged') is True):
            return PersistedStop(True, f'{self.path}: not a {FORMAT!r} record saying engaged: '
                                       'counted as engaged')
        since = doc.get('since_wall_ns')
        since = since if isinstance(since, int) else None
        when = (time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since / 1e9))
                if since is not None else 'an unknown time')
        return PersistedStop(True, f'engaged since {when} (persisted in {self.path})', since)

    def engage(self, since_wall_ns: int, by: str) -> str:
        """Persist an engaged stop; '' when done, else why not (the stop holds anyway)."""
        doc = {'format': FORMAT, 'engaged': True, 'since_wall_ns': int(since_wall_ns),
               'host': socket.gethostname(), 'by': by}
        tmp = self.path.with_name(f'.{self.path.name}.{os.getpid()}.tmp')
        try:
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, (json.dumps(doc) + '\n').encode('utf-8'))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            self._sync_dir()
        except OSError as err:
            try:
                tmp.unlink()
            except OSError:
                pass
            return f'cannot persist the stop in {self.path}: {err.strerror or err}'
        return ''

    def clear(self) -> str:
        """Remove the persisted stop (the reset); '' when done or nothing was there, else why
        not (the reset must then fail: the stop would come back at the next start)."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            return ''
        except OSError as err:
            return f'cannot remove {self.path}: {err.strerror or err}'
        self._sync_dir()
        return ''

    def _sync_dir(self) -> None:
        try:
            fd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)
