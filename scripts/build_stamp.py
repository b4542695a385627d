#!/usr/bin/env python3
"""The build stamp of ros_ws (scripts/setup.sh builds only when it changed; docs/setup.md).

    python3 scripts/build_stamp.py SRC_DIR [EXTRA ...]

Prints a SHA-256 over what a colcon build with ``--symlink-install`` depends on: the list of
files under SRC_DIR, the content of every file that is not a Python module (package.xml,
setup.py, setup.cfg, CMakeLists.txt, .msg, config, resource; ``setup.py`` is a module but holds
the entry points) and the EXTRA strings (the venv, the colcon options). Python modules are
symlinked into the install, so editing one changes nothing here; adding, removing or renaming
any file does. Caches (``__pycache__``, ``.pytest_cache``, ``*.pyc``) are left out.
"""

from __future__ import annotations

import hashlib
import os
import sys


def stamp(src: str, extra: list[str] | tuple[str, ...] = ()) -> str:
    """The stamp of the tree ``src`` (see the module doc)."""
    h = hashlib.sha256('\n'.join(extra).encode() + b'\n')
    for d, dirs, files in os.walk(src):
        dirs[:] = sorted(x for x in dirs if x not in ('__pycache__', '.pytest_cache'))
        for f in sorted(files):
            if f.endswith(('.pyc', '.pyo')):
                continue
            path = os.path.join(d, f)
            h.update(os.path.relpath(path, src).encode() + b'\0')
            if not f.endswith('.py') or f == 'setup.py':
                with open(path, 'rb') as fh:
                    h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()


if __name__ == '__main__':
    if len(sys.argv) < 2 or not os.path.isdir(sys.argv[1]):
        print('build_stamp: usage: build_stamp.py SRC_DIR [EXTRA ...]', file=sys.stderr)
        sys.exit(2)
    print(stamp(sys.argv[1], sys.argv[2:]))
