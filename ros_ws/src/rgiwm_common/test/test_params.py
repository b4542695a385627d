"""The parameter reader names the file and the field in every error."""

import dataclasses

import pytest

from rgiwm_common import ParameterError, build_dataclass, flatten, read_ros_parameters


@dataclasses.dataclass(frozen=True)
class Example:
    inertia_kgm2: float = dataclasses.field(default=0.3, metadata={'gt': 0.0})
    steps: int = 10
    method: str = dataclasses.field(default='proposed',
                                    metadata={'choices': ('proposed', 'conventional')})
    names: tuple[str, ...] = ('rear_left', 'rear_right')


def write(tmp_path, text):
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    return path


def test_wildcard_and_node_section_merge(tmp_path):
    path = write(tmp_path, '/**:\n  ros__parameters:\n    a: {b: 1, c: 2}\n'
                           'sim:\n  ros__parameters:\n    a: {c: 3}\n')
    assert flatten(read_ros_parameters(path, 'sim')) == {'a.b': 1, 'a.c': 3}


def test_defaults_and_conversion():
    ex = build_dataclass(Example, {'inertia_kgm2': 1, 'names': ['x']})
    assert ex == Example(inertia_kgm2=1.0, names=('x',))
    assert isinstance(ex.inertia_kgm2, float)


@pytest.mark.parametrize('values, field', [
    ({'inertia_kgm2': -1.0}, 'inertia_kgm2'),
    ({'inertia_kgm2': 'heavy'}, 'inertia_kgm2'),
    ({'inertia_kgm2': float('nan')}, 'inertia_kgm2'),
    ({'steps': 2.5}, 'steps'),
    ({'method': 'pid'}, 'method'),
    ({'inertia_kg': 0.3}, 'inertia_kg'),
])
def test_errors_name_the_field(values, field):
    with pytest.raises(ParameterError, match=f'wheel.{field}'):
        build_dataclass(Example, values, where='wheel.')


@pytest.mark.parametrize('text, fragment', [
    ('a: [1, 2\n', 'not valid YAML'),
    ('sim:\n  params: {}\n', 'ros__parameters'),
    ('other:\n  ros__parameters: {}\n', 'no section'),
])
def test_bad_files(tmp_path, text, fragment):
    with pytest.raises(ParameterError, match=fragment):
        read_ros_parameters(write(tmp_path, text), 'sim')


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match='cannot read'):
        read_ros_parameters(tmp_path / 'nope.yaml')
