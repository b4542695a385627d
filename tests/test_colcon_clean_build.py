"""colcon builds every package of ros_ws/src from nothing (build and install in tmp_path).

Same flags as scripts/setup.sh, but a fresh --build-base/--install-base/--log-base and an
environment with only the venv as underlay, so the workspace's own build cannot help.
"""

from __future__ import annotations

import os
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from rgiwm_testproc import ROOT

EXPECTED = {'rgiwm_interfaces', 'rgiwm_common', 'rgiwm_sim', 'rgiwm_control', 'rgiwm_can_bridge',
            'rgiwm_lab',
            'rgiwm_bags', 'rgiwm_batch', 'rgiwm_launch'}


def workspace_packages() -> set[str]:
    """Names in every ros_ws/src/*/package.xml."""
    return {ET.parse(p).getroot().findtext('name')
            for p in (ROOT / 'ros_ws' / 'src').glob('*/package.xml')}


def underlay_only_env() -> dict[str, str]:
    """os.environ without the workspace's install space: the venv is the only prefix."""
    venv = os.environ['VIRTUAL_ENV']
    install = str(ROOT / 'ros_ws' / 'install')
    env = {k: v for k, v in os.environ.items() if k not in ('COLCON_PREFIX_PATH', 'PYTHONPATH')}
    env['AMENT_PREFIX_PATH'] = venv
    env['CMAKE_PREFIX_PATH'] = venv
    for var in ('LD_LIBRARY_PATH', 'PATH'):
        parts = [p for p in env.get(var, '').split(os.pathsep) if p and not p.startswith(install)]
        env[var] = os.pathsep.join(parts)
    return env


def test_colcon_builds_every_package_from_clean(tmp_path: Path):
    packages = workspace_packages()
    assert EXPECTED <= packages, f'missing from ros_ws/src: {EXPECTED - packages}'
    venv = os.environ['VIRTUAL_ENV']
    done = subprocess.run(
        ['colcon', '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(ROOT / 'ros_ws' / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--symlink-install',
         '--cmake-args', f'-DPython3_EXECUTABLE={venv}/bin/python', '-DBUILD_TESTING=OFF'],
        cwd=tmp_path, env=underlay_only_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, (f'colcon build failed:\n{done.stdout[-4000:]}\n'
                                  f'{done.stderr[-4000:]}')

    install = tmp_path / 'install'
    for name in packages:
        assert (install / name / 'share' / name / 'package.xml').is_file(), name
        index = install / name / 'share' / 'ament_index' / 'resource_index' / 'packages' / name
        assert index.is_file(), f'{name} not in the ament index'
    # the interfaces package generated and installed its Python message modules and libraries
    site = (install / 'rgiwm_interfaces' / 'lib' / 'python3.11' / 'site-packages'
            / 'rgiwm_interfaces')
    for module in ('_wheel_controller_state.py', '_wheel_ground_truth.py', '_gear_collision.py'):
        assert (site / 'msg' / module).is_file(), module
    libs = {p.name for p in (install / 'rgiwm_interfaces' / 'lib').glob('*.so')}
    assert 'librgiwm_interfaces__rosidl_typesupport_fastrtps_c.so' in libs, sorted(libs)
