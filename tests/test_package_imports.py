"""Every package's imports against its package.xml and the documented dependency order.

Read from the source (ast), every non-test module of every ament_python package under ros_ws/src
(``<package>/<package>/**/*.py``; imports under ``if TYPE_CHECKING:`` are for annotations only
and do not count):

- each imported rgiwm package and ROS package (a name in the ament index of this environment:
  rclpy, sensor_msgs, ...) other than the package itself is declared in its package.xml as
  ``<exec_depend>`` or ``<depend>``, so that rosdep and colcon know what a package needs;
- no package imports one on its own level or above it (docs/architecture.md, "Packages":
  ``rgiwm_interfaces``, then ``rgiwm_common`` at the bottom; ``rgiwm_sim``, ``rgiwm_control``
  and ``rgiwm_can_bridge`` on it only; ``rgiwm_lab``, ``rgiwm_bags`` and ``rgiwm_batch`` above
  them; ``rgiwm_launch`` on top). So the bridge, which runs on the car, never pulls in the
  simulator.

And the plant's parameters have one door: every name of ``rgiwm_common.plant_params`` (the
dataclasses, the one plant-file reader) is imported from there, never through
``rgiwm_sim.plant`` (modules, tests, scripts).
"""

from __future__ import annotations

import ast
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rgiwm_common import plant_params

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'ros_ws/src'

#: The documented order (docs/architecture.md): a package imports only packages of a lower level.
LEVELS = {
    'rgiwm_interfaces': 0,
    'rgiwm_common': 1,
    'rgiwm_sim': 2, 'rgiwm_control': 2, 'rgiwm_can_bridge': 2,
    'rgiwm_lab': 3, 'rgiwm_bags': 3, 'rgiwm_batch': 3,
    'rgiwm_launch': 4,
}


def python_packages() -> list[str]:
    """The ament_python packages of the tree (a module directory named like the package)."""
    return sorted(p.name for p in SRC.iterdir()
                  if (p / 'package.xml').is_file() and (p / p.name / '__init__.py').is_file())


def ament_packages() -> set[str]:
    """Every package name of the ament index of this environment (ROS and the workspace)."""
    names: set[str] = set()
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        index = Path(prefix) / 'share/ament_index/resource_index/packages'
        if index.is_dir():
            names |= {p.name for p in index.iterdir()}
    return names


def declared(package_xml: Path) -> set[str]:
    """The <exec_depend> and <depend> entries of a package.xml."""
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for tag in ('exec_depend', 'depend') for e in root.iter(tag)
            if e.text}


def _type_checking_only(node: ast.If) -> bool:
    test = node.test
    return ((isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING')
            or (isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING'))


def imports(path: Path) -> dict[str, int]:
    """{top-level module imported by ``path``: first line}, absolute imports only, without
    those under ``if TYPE_CHECKING:``."""
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    skip = {id(n) for node in ast.walk(tree)
            if isinstance(node, ast.If) and _type_checking_only(node)
            for stmt in node.body for n in ast.walk(stmt)}
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [node.module]
        else:
            continue
        for name in names:
            found.setdefault(name.split('.')[0], node.lineno)
    return found


def violations(package: str, known: set[str]) -> list[str]:
    """What ``package``'s modules import against its package.xml and the order."""
    pkg = SRC / package
    deps = declared(pkg / 'package.xml')
    out = []
    for path in sorted((pkg / package).rglob('*.py')):
        rel = path.relative_to(ROOT)
        for name, line in sorted(imports(path).items()):
            if name == package or not (name in known or name in LEVELS):
                continue
            if name not in deps:
                out.append(f'{rel}:{line}: imports {name}, not declared in '
                           f'{package}/package.xml (<exec_depend>{name}</exec_depend>)')
            if name in LEVELS and LEVELS[name] >= LEVELS[package]:
                out.append(f'{rel}:{line}: imports {name}, which is not below {package} in '
                           'the dependency order (docs/architecture.md)')
    return out


def test_every_python_package_has_its_level():
    assert set(python_packages()) <= set(LEVELS), set(python_packages()) - set(LEVELS)


@pytest.mark.parametrize('package', python_packages())
def test_imports_are_declared_and_point_down(package):
    known = ament_packages()
    assert 'rclpy' in known, 'no ament index (AMENT_PREFIX_PATH): run scripts/test.sh'
    bad = violations(package, known)
    assert not bad, '\n'.join(bad)


def test_the_checker_catches_an_undeclared_and_an_upward_import(tmp_path):
    pkg = tmp_path / 'rgiwm_sim'
    (pkg / 'rgiwm_sim').mkdir(parents=True)
    (pkg / 'package.xml').write_text(
        '<package format="3"><name>rgiwm_sim</name><exec_depend>rgiwm_common</exec_depend>'
        '<depend>rclpy</depend></package>')
    (pkg / 'rgiwm_sim' / 'a.py').write_text(
        'from typing import TYPE_CHECKING\nimport numpy\nimport rclpy.node\n'
        'from rgiwm_common import x\nfrom rgiwm_sim.plant import y\nfrom . import z\n'
        'if TYPE_CHECKING:\n    from rgiwm_bags import w\n'
        'def f():\n    from sensor_msgs.msg import JointState\n    import rgiwm_launch.cli\n')
    global ROOT, SRC
    saved, (ROOT, SRC) = (ROOT, SRC), (tmp_path, tmp_path)
    try:
        found = violations('rgiwm_sim', {'rclpy', 'sensor_msgs', 'rgiwm_common'})
    finally:
        ROOT, SRC = saved
    assert found == [
        'rgiwm_sim/rgiwm_sim/a.py:11: imports rgiwm_launch, not declared in '
        'rgiwm_sim/package.xml (<exec_depend>rgiwm_launch</exec_depend>)',
        'rgiwm_sim/rgiwm_sim/a.py:11: imports rgiwm_launch, which is not below rgiwm_sim in '
        'the dependency order (docs/architecture.md)',
        'rgiwm_sim/rgiwm_sim/a.py:10: imports sensor_msgs, not declared in '
        'rgiwm_sim/package.xml (<exec_depend>sensor_msgs</exec_depend>)'], found


def plant_params_through_the_simulator(path: Path) -> list[str]:
    """Imports of rgiwm_common.plant_params' names from rgiwm_sim.plant in ``path``."""
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    return [f'{path.relative_to(ROOT)}:{node.lineno}: imports {a.name} from rgiwm_sim.plant '
            '(the one door: rgiwm_common.plant_params)'
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module == 'rgiwm_sim.plant'
            for a in node.names if a.name in plant_params.__all__]


def test_the_plant_parameters_have_one_door():
    paths = [p for pkg in python_packages() for p in sorted((SRC / pkg).rglob('*.py'))]
    paths += sorted((ROOT / 'scripts').glob('*.py')) + sorted((ROOT / 'tests').rglob('*.py'))
    bad = [v for p in paths for v in plant_params_through_the_simulator(p)]
    assert not bad, '\n'.join(bad)
