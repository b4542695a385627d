"""Parameter files: the defaults load, a bad field is named."""

from pathlib import Path

import pytest

from rgiwm_can_bridge.params import (BridgeParams, FakeCarParams, ParameterError,
                                     load_bridge_params, load_fake_car_params)

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_default_files_equal_the_dataclass_defaults():
    assert load_bridge_params(CONFIG / 'can_bridge.yaml') == BridgeParams()
    car = load_fake_car_params(CONFIG / 'fake_car.yaml')
    assert car == FakeCarParams()


@pytest.mark.parametrize('body, field', [
    ('safety: {command_timeout_s: -1.0}', 'safety.command_timeout_s'),
    ('safety: {comand_timeout_s: 0.1}', 'safety.comand_timeout_s'),
    ('safety: {max_abs_torque_nm: 400.0}', 'safety.max_abs_torque_nm'),
    ('bus: {bitrate: fast}', 'bus.bitrate'),
    ('bus: can0', 'bus'),
    ('wheels: [rear_left, front_left]', 'wheels[1]'),
    ('max_counter_delta: 0', 'max_counter_delta'),
    ('fault_frame_period_s: .nan', 'fault_frame_period_s'),
])
def test_bad_field_is_named(tmp_path, body, field):
    path = tmp_path / 'b.yaml'
    path.write_text(f'can_bridge:\n  ros__parameters:\n    {body}\n')
    with pytest.raises(ParameterError) as err:
        load_bridge_params(path)
    assert f'{path}: {field}' in str(err.value)


def test_override_merges_with_defaults(tmp_path):
    path = tmp_path / 'b.yaml'
    path.write_text('/**:\n  ros__parameters:\n    bus: {channel: can1}\n'
                    'can_bridge:\n  ros__parameters:\n    safety: {command_timeout_s: 0.05}\n')
    p = load_bridge_params(path)
    assert p.bus.channel == 'can1' and p.bus.interface == 'socketcan'
    assert p.safety.command_timeout_s == 0.05 and p.safety.encoder_timeout_s == 0.005


def test_fake_car_plant_factory_checked(tmp_path):
    path = tmp_path / 'f.yaml'
    path.write_text('fake_car:\n  ros__parameters:\n    plant_factory: nomodule\n')
    with pytest.raises(ParameterError, match='plant_factory'):
        load_fake_car_params(path)
