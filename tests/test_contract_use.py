"""The dependency and contract rules of the tree, read from the source (issue 10's acceptance).

- Nothing in rgiwm_sim, rgiwm_control or rgiwm_can_bridge imports rgiwm_bags: the simulator
  and the controllers do not depend on the bag tools.
- No module outside the contract (rgiwm_common.contract, rgiwm_common.contract_ros) builds a
  topic name of the contract, a QoS profile or a stamp conversion: every node, the recorder,
  the probes, the report, the scripts and the test helpers take them from the contract.

Scanned: every package module, every script, every test helper (test_*.py files are exempt:
their assertions may spell out what the contract must give).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from rgiwm_common.contract import TOPICS

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = {ROOT / 'ros_ws/src/rgiwm_common/rgiwm_common/contract.py',
            ROOT / 'ros_ws/src/rgiwm_common/rgiwm_common/contract_ros.py'}
LEAVES = {t.leaf.rsplit('/', 1)[-1] for t in TOPICS}
GLOBAL_NAMES = {t.leaf for t in TOPICS if not t.per_wheel}


def sources() -> list[Path]:
    out = []
    for pkg in sorted((ROOT / 'ros_ws/src').iterdir()):
        out += sorted((pkg / pkg.name).glob('**/*.py')) if (pkg / pkg.name).is_dir() else []
        out += [p for p in sorted((pkg / 'test').glob('*.py')) if not p.name.startswith('test_')]
    out += sorted((ROOT / 'scripts').glob('*.py'))
    out += sorted((ROOT / 'tests/helpers').glob('*.py'))
    return [p for p in out if p not in CONTRACT]


def _strings(node: ast.AST):
    """Literal strings of a node: plain constants, and the literal parts of f-strings joined
    with '{}' for each placeholder."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        yield node.value
    elif isinstance(node, ast.JoinedStr):
        yield ''.join(v.value if isinstance(v, ast.Constant) else '{}' for v in node.values)


def violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    rel = path.relative_to(ROOT)
    out = []
    skip = set()      # docstrings, and the literal parts of f-strings (checked as a whole)
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            skip |= {id(v) for v in node.values}
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = getattr(node, 'body', [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                skip.add(id(body[0].value))
    for node in ast.walk(tree):
        line = getattr(node, 'lineno', 0)
        if isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, 'id', '')
            if name == 'QoSProfile':
                out.append(f'{rel}:{line}: builds a QoSProfile (use rgiwm_common.contract_ros)')
            if name == 'Time' and any(k.arg == 'nanosec' for k in node.keywords):
                out.append(f'{rel}:{line}: builds a Time stamp (use contract_ros.to_time_msg)')
        if isinstance(node, ast.Attribute) and node.attr == 'nanosec':
            out.append(f'{rel}:{line}: converts a stamp by hand (use contract.time_ns, '
                       'header_stamp_ns or contract_ros.to_time_msg)')
        if id(node) in skip:
            continue
        for text in _strings(node):
            tail = text.rsplit('/', 1)[-1]
            if text in GLOBAL_NAMES or (('/' in text) and tail in LEAVES and
                                        not text.startswith(('http', '.'))):
                out.append(f'{rel}:{line}: builds the topic name {text!r} (use '
                           'rgiwm_common.contract)')
    return out


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize('package', ['rgiwm_sim', 'rgiwm_control', 'rgiwm_can_bridge'])
def test_simulator_controllers_and_bridge_do_not_import_the_bag_tools(package):
    pkg = ROOT / 'ros_ws/src' / package
    bad = [f'{p.relative_to(ROOT)} imports {m}'
           for p in sorted(pkg.glob('**/*.py')) if '/build/' not in str(p)
           for m in imported_modules(p) if m == 'rgiwm_bags' or m.startswith('rgiwm_bags.')]
    assert not bad, '\n'.join(bad)


def test_only_the_contract_builds_topic_names_qos_and_stamps():
    found = [v for path in sources() for v in violations(path)]
    assert not found, f'{len(found)} places outside the contract module:\n' + '\n'.join(found)


def test_the_checker_catches_what_it_forbids(tmp_path):
    sample = tmp_path / 'sample.py'
    sample.write_text(
        'from rclpy.qos import QoSProfile\n'
        'q = QoSProfile(depth=1)\n'
        "def f(w, msg):\n    return f'/{w}/encoders', msg.header.stamp.nanosec, '/clock'\n")
    global ROOT
    root, ROOT = ROOT, tmp_path
    try:
        found = violations(sample)
    finally:
        ROOT = root
    assert len(found) == 4, found
