"""scripts/build_stamp.py: what makes scripts/setup.sh build again, and what does not."""

from __future__ import annotations

import importlib.util

from rgiwm_testproc import ROOT

_spec = importlib.util.spec_from_file_location('build_stamp', ROOT / 'scripts' / 'build_stamp.py')
build_stamp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build_stamp)


def _tree(tmp_path):
    src = tmp_path / 'src'
    pkg = src / 'pkg'
    (pkg / 'pkg').mkdir(parents=True)
    (pkg / 'config').mkdir()
    (pkg / 'package.xml').write_text('<package><name>pkg</name></package>\n')
    (pkg / 'setup.py').write_text("entry_points={'console_scripts': ['a = pkg.a:main']}\n")
    (pkg / 'pkg' / 'a.py').write_text('def main():\n    return 0\n')
    (pkg / 'config' / 'p.yaml').write_text('a: 1\n')
    return src, pkg


def test_a_python_edit_needs_no_build_but_everything_else_does(tmp_path):
    src, pkg = _tree(tmp_path)
    base = build_stamp.stamp(str(src), ['venv', 'opts'])
    assert build_stamp.stamp(str(src), ['venv', 'opts']) == base          # deterministic
    (pkg / 'pkg' / 'a.py').write_text('def main():\n    return 1\n')      # symlinked: live
    (pkg / 'pkg' / '__pycache__').mkdir()
    (pkg / 'pkg' / '__pycache__' / 'a.cpython-311.pyc').write_bytes(b'x')
    assert build_stamp.stamp(str(src), ['venv', 'opts']) == base
    changes = [
        lambda: (pkg / 'config' / 'p.yaml').write_text('a: 2\n'),           # data file content
        lambda: (pkg / 'pkg' / 'b.py').write_text(''),                       # a new module
        lambda: (pkg / 'setup.py').write_text("entry_points={}\n"),          # entry points
        lambda: (pkg / 'package.xml').write_text('<package><name>q</name></package>\n'),
        lambda: (pkg / 'config' / 'p.yaml').unlink(),                        # a removed file
    ]
    seen = {base}
    for change in changes:
        change()
        now = build_stamp.stamp(str(src), ['venv', 'opts'])
        assert now not in seen, change
        seen.add(now)
    assert build_stamp.stamp(str(src), ['other venv', 'opts']) not in seen


def test_the_workspace_stamp_is_what_setup_wrote():
    """After scripts/setup.sh (test.sh runs it unless told not to), the install's stamp is the
    stamp of the tree as it is: a second setup.sh builds nothing."""
    stamp_file = ROOT / 'ros_ws' / 'install' / '.rgiwm-build-stamp'
    venv = ROOT / '.venv'
    assert stamp_file.is_file(), 'no build stamp: run scripts/setup.sh'
    want = build_stamp.stamp(str(ROOT / 'ros_ws' / 'src'),
                             [str(venv), '--symlink-install -DBUILD_TESTING=OFF'])
    assert stamp_file.read_text().strip() == want
