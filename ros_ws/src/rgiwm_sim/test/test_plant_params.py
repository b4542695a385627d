"""config/plant.yaml is Table III, and the loader names the field of every mistake."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import parameter_dict_from_yaml_file

from rgiwm_common import ParameterError
from rgiwm_common.plant_params import PlantParams, WheelParams, load_plant_params

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'plant.yaml'


def _document() -> dict:
    return yaml.safe_load(CONFIG.read_text(encoding='utf-8'))


def _write(tmp_path: Path, doc: dict) -> Path:
    path = tmp_path / 'plant.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _plant(doc: dict) -> dict:
    return doc['rgiwm_sim']['ros__parameters']['plant']


def test_default_file_is_table3():
    assert load_plant_params(CONFIG) == PlantParams.table3()


def test_default_file_sets_every_field_with_a_commented_unit():
    # Every parameter is written out (none left to a code default) and carries a comment.
    plant = _plant(_document())
    wheel_fields = set(WheelParams.__dataclass_fields__)
    assert set(plant['wheel']) == wheel_fields - {'initial_gap_position'}
    for name in ('rear_left', 'rear_right'):
        assert plant[name] == {'initial_gap_position': -1.0}
    assert set(plant) == set(PlantParams.__dataclass_fields__) - {'wheels'} | \
        {'wheel', 'rear_left', 'rear_right'}
    for line in CONFIG.read_text(encoding='utf-8').splitlines():
        if re.match(r'^\s+\w+: \S', line):  # a key with a value
            assert '#' in line, line


def test_default_file_is_a_valid_ros_parameter_file():
    # The same file parsed by rclpy's own reader (no node, no DDS).
    params = parameter_dict_from_yaml_file(str(CONFIG), target_nodes=['rgiwm_sim'])
    assert params['plant.wheel.motor_inertia_kgm2'].value.double_value == 0.3
    assert params['plant.substeps'].value.integer_value == 10
    assert params['plant.rear_right.initial_gap_position'].value.double_value == -1.0


def test_per_wheel_override_applies_to_that_wheel_only(tmp_path):
    doc = _document()
    _plant(doc)['rear_right']['backlash_width_rad'] = 0.05
    params = load_plant_params(_write(tmp_path, doc))
    assert params.wheel('rear_right').backlash_width_rad == 0.05
    assert params.wheel('rear_left') == WheelParams()
    assert params.wheel('rear_right') == WheelParams(backlash_width_rad=0.05)


def test_wildcard_section_is_read_and_the_node_section_wins(tmp_path):
    doc = _document()
    doc['/**'] = {'ros__parameters': {'plant': {'substeps': 4, 'control_period_s': 0.002}}}
    _plant(doc)['substeps'] = 5
    del _plant(doc)['control_period_s']
    params = load_plant_params(_write(tmp_path, doc))
    assert (params.substeps, params.control_period_s) == (5, 0.002)


def _set(path: tuple[str, ...], value):
    def change(doc):
        node = _plant(doc)
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


def _delete(path: tuple[str, ...]):
    def change(doc):
        node = doc
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


MALFORMED = {
    # case: (change, the field the message must name, what else it must say)
    'unknown wheel key': (_set(('wheel', 'motor_inertia'), 0.3), 'wheel.motor_inertia',
                          'unknown'),
    'unknown top key': (_set(('substep',), 10), 'substep', 'unknown'),
    'unknown per-wheel key': (_set(('rear_left', 'backlash'), 0.01), 'rear_left.backlash',
                              'unknown'),
    'negative inertia': (_set(('wheel', 'motor_inertia_kgm2'), -0.3), 'wheel.motor_inertia_kgm2',
                         '> 0'),
    'negative per-wheel inertia': (_set(('rear_right', 'load_inertia_kgm2'), -1.0),
                                   'rear_right.load_inertia_kgm2', '> 0'),
    'string for a number': (_set(('wheel', 'joint_stiffness_nm_per_rad'), '600'),
                            'wheel.joint_stiffness_nm_per_rad', 'number'),
    'string for an integer': (_set(('substeps',), 'ten'), 'substeps', 'integer'),
    'float for an integer': (_set(('substeps',), 10.0), 'substeps', 'integer'),
    'number for a bool': (_set(('wheel', 'tire_enabled'), 1), 'wheel.tire_enabled',
                          'true or false'),
    'non-finite': (_set(('wheel', 'gear_ratio'), float('nan')), 'wheel.gear_ratio', 'finite'),
    'zero substeps': (_set(('substeps',), 0), 'substeps', '>= 1'),
    'gap position out of range': (_set(('rear_left', 'initial_gap_position'), -1.5),
                                  'rear_left.initial_gap_position', '>= -1'),
    'missing plant namespace': (_delete(('rgiwm_sim', 'ros__parameters', 'plant')), 'plant',
                                'missing'),
    'wheel is not a mapping': (_set(('wheel',), 0.3), 'wheel', 'mapping'),
}


@pytest.mark.parametrize('case', sorted(MALFORMED))
def test_malformed_file_raises_naming_the_field(tmp_path, case):
    change, field, detail = MALFORMED[case]
    doc = copy.deepcopy(_document())
    change(doc)
    path = _write(tmp_path, doc)
    with pytest.raises(ParameterError) as err:
        load_plant_params(path)
    message = str(err.value)
    assert str(path) in message
    assert re.search(rf'(^|[ .]){re.escape(field)}:', message), message
    assert detail in message, message


def test_missing_node_section_and_missing_file_raise(tmp_path):
    doc = _document()
    doc['other_node'] = doc.pop('rgiwm_sim')
    with pytest.raises(ParameterError, match='rgiwm_sim'):
        load_plant_params(_write(tmp_path, doc))
    with pytest.raises(ParameterError, match='cannot read'):
        load_plant_params(tmp_path / 'absent.yaml')
