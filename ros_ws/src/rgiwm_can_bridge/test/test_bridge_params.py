"""Parameter files: the defaults load, a bad field is named."""

from pathlib import Path

import pytest

from rgiwm_can_bridge.params import (BridgeParams, ParameterError, load_bridge_params,
                                     load_fake_car_params)

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_default_file_equals_the_dataclass_defaults():
    assert load_bridge_params(CONFIG / 'can_bridge.yaml') == BridgeParams()


@pytest.mark.parametrize('body, field', [
    ('safety: {command_timeout_s: -1.0}', 'safety.command_timeout_s'),
    ('safety: {comand_timeout_s: 0.1}', 'safety.comand_timeout_s'),
    ('safety: {max_abs_torque_nm: 400.0}', 'safety.max_abs_torque_nm'),
    ('bus: {bitrate: fast}', 'bus.bitrate'),
    ('bus: can0', 'bus'),
    ('wheels: [rear_left, front_left]', 'wheels[1]'),
    ('max_counter_delta: 0', 'max_counter_delta'),
    ('fault_frame_period_s: .nan', 'fault_frame_period_s'),
    # upper bounds: a huge timeout turns a watchdog off
    ('safety: {command_timeout_s: 1.0e+9}', 'safety.command_timeout_s: must be <= 0.1'),
    ('safety: {command_max_age_s: 1.0e+9}', 'safety.command_max_age_s: must be <= 0.1'),
    ('safety: {encoder_timeout_s: 0.2}', 'safety.encoder_timeout_s: must be <= 0.1'),
    ('safety: {command_timeout_s: 0.0001}', 'safety.command_timeout_s: must be >= 0.001'),
    ('safety: {answer_window_n: 0}', 'safety.answer_window_n'),
    ('safety: {answer_window_n: 100000}', 'safety.answer_window_n: must be <= 1000'),
    ('safety: {recovery_good_commands_n: 1000000}', 'safety.recovery_good_commands_n'),
    ('fault_frame_period_s: 1.0e+9', 'fault_frame_period_s: must be <= 0.025'),
    ('idle_bus_s: 1.0e+9', 'idle_bus_s: must be <= 10.0'),
    ('idle_bus_s: 0.02\n    safety: {encoder_timeout_s: 0.05}',
     'idle_bus_s: must be >= safety.encoder_timeout_s'),
    ('diagnostics_period_s: 1.0e+9', 'diagnostics_period_s'),
    ('log_throttle_s: 1.0e+9', 'log_throttle_s'),
    ('shutdown_zero_frames_n: 1000000', 'shutdown_zero_frames_n'),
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


@pytest.mark.parametrize('body, field', [
    ('inverter_timeout_s: 1.0e+9', 'inverter_timeout_s: must be <= 0.1'),
    ('inverter_timeout_s: 0.0', 'inverter_timeout_s: must be >= 0.001'),
    ('period_s: 1.0e+9', 'period_s: must be <= 0.1'),
    ('inverter_max_abs_torque_nm: 1000.0', 'inverter_max_abs_torque_nm'),
    ('max_lag_periods_n: 1000000000', 'max_lag_periods_n'),
    ('status_every_n: 1000000000', 'status_every_n'),
    ('recorder_batch_steps: 0', 'recorder_batch_steps: must be >= 1'),
    ('recorder_batch_steps: 101', 'recorder_batch_steps: must be <= 100'),
])
def test_fake_car_bad_field_is_named(tmp_path, body, field):
    path = tmp_path / 'f.yaml'
    path.write_text(f'fake_car:\n  ros__parameters:\n    {body}\n')
    with pytest.raises(ParameterError) as err:
        load_fake_car_params(path)
    assert f'{path}: {field}' in str(err.value)
    assert '\n' not in str(err.value)


def test_the_controllers_torque_limit_bound_is_the_largest_frame_torque():
    """ControllerParams.motor_torque_limit_nm is bounded by what a command frame can carry."""
    from rgiwm_can_bridge.safety import MAX_FRAME_TORQUE_NM
    from rgiwm_control.design import MAX_MOTOR_TORQUE_NM
    assert MAX_MOTOR_TORQUE_NM == pytest.approx(MAX_FRAME_TORQUE_NM, abs=1e-9)
