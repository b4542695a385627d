"""Scenario files: the limits of rgiwm_control.reference (issue 9, sec. 5), each a one-line
ParameterError naming the file and the field, raised when the file is read."""

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rgiwm_common import ParameterError
from rgiwm_control.reference import (MAX_ABS_TORQUE_NM, MAX_POINTS, MAX_TIME_S, Profile,
                                     Trajectory, load_scenario)

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'paper_start.yaml'


def scenario_file(tmp_path, name='s', duration='10.0', method='proposed', wheel='rear_left',
                  profile='{profile: ramp, final_nm: 64.0, ramp_time_s: 10.0}'):
    path = tmp_path / 'scenario.yaml'
    path.write_text(textwrap.dedent(f'''\
        rgiwm_reference:
          ros__parameters:
            scenario:
              name: {name}
              duration_s: {duration}
              {method}:
                {wheel}: {profile}
        '''))
    return path


def error_of(path) -> str:
    with pytest.raises(ParameterError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert '\n' not in msg and msg.startswith(f'{path}: scenario.'), msg
    return msg


def test_the_paper_scenario_is_within_the_limits():
    s = load_scenario(CONFIG)
    assert s.name == 'paper_start' and s.duration_s == 10.0
    assert set(s.profiles) == {'proposed', 'conventional'}
    assert s.trajectory('proposed', 'rear_left')(10.0) == 64.0


def test_sine_with_a_nanosecond_sample_period_is_refused_before_allocating(tmp_path):
    """The issue's case: 1e-9 s over 10 s would be 1e10 points (the reference node reached 5 GB).
    Refused from the numbers alone: the child below reads the file and builds every trajectory,
    as the reference node does, under an address-space cap of 200 MB above its size, which
    1e10 points (or even 1e8) would exceed many times."""
    path = scenario_file(tmp_path, profile='{profile: sine, amplitude_nm: 5.0, '
                                           'sample_period_s: 1.0e-9, duration_s: 10.0}')
    msg = error_of(path)
    assert 'proposed.rear_left.sample_period_s' in msg and f'at most {MAX_POINTS} points' in msg
    assert 'must be >= duration_s / 100000 = 0.0001 s' in msg
    code = textwrap.dedent('''
        import resource, sys
        from rgiwm_control.reference import load_scenario
        from rgiwm_common.cli import run_cli
        vm = [int(l.split()[1]) * 1024 for l in open('/proc/self/status')
              if l.startswith('VmSize')][0]
        resource.setrlimit(resource.RLIMIT_AS, (vm + 200 * 2**20,) * 2)
        def main(argv):
            s = load_scenario(sys.argv[1])
            return len([s.trajectory(m, w) for m in s.profiles for w in s.profiles[m]]) and 0
        sys.exit(run_cli(main, None, 'reference'))''')
    res = subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2 and res.stderr.count('\n') == 1, res.stderr[-2000:]
    assert 'sample_period_s' in res.stderr and 'Traceback' not in res.stderr


def test_the_point_limit_holds_for_profiles_built_in_code():
    with pytest.raises(ParameterError, match='sample_period_s: must be >= duration_s / 100000'):
        Trajectory.from_profile(Profile(profile='sine', sample_period_s=1e-9, duration_s=10.0))
    # at the limit: MAX_POINTS + 2 breakpoints (the held start value and the closing point)
    t = Trajectory.from_profile(Profile(profile='sine', sample_period_s=1e-4, duration_s=10.0,
                                        amplitude_nm=1.0, frequency_hz=1.0))
    assert len(t.times_s) == MAX_POINTS + 2


def test_aliased_sine_is_refused(tmp_path):
    msg = error_of(scenario_file(tmp_path, profile='{profile: sine, frequency_hz: 600.0}'))
    assert 'frequency_hz: must be <= 0.5 / sample_period_s = 500 Hz' in msg


@pytest.mark.parametrize('name', ['../../tmp/escape', 'a/b', '..', '.hidden', '"x y"',
                                  'x' * 65, '"-rf"'])
def test_a_name_must_be_one_safe_path_component(tmp_path, name):
    msg = error_of(scenario_file(tmp_path, name=name))
    assert 'scenario.name: must match [A-Za-z0-9][A-Za-z0-9_.-]{0,63}' in msg


def test_a_misspelled_wheel_is_named(tmp_path):
    msg = error_of(scenario_file(tmp_path, wheel='rear_lfet'))
    assert msg.endswith('scenario.proposed.rear_lfet: unknown wheel (known: rear_left, rear_right)')


def test_an_unknown_method_is_named(tmp_path):
    msg = error_of(scenario_file(tmp_path, method='propsed'))
    assert "scenario.'propsed': unknown key" in msg


@pytest.mark.parametrize('duration', ['-1', '0', '.nan', '.inf', '1.0e+9', 'ten', 'true'])
def test_the_run_length_is_positive_finite_and_bounded(tmp_path, duration):
    msg = error_of(scenario_file(tmp_path, duration=duration))
    assert f'scenario.duration_s: must be a number in (0, {MAX_TIME_S:g}] s' in msg


@pytest.mark.parametrize('field, value, fragment', [
    ('ramp_time_s', '0.0', 'must be > 0.0'),
    ('ramp_time_s', '1.0e+6', f'must be <= {MAX_TIME_S}'),
    ('start_s', '-1.0', 'must be >= 0.0'),
    ('hold_s', '.inf', 'must be finite'),
    ('final_nm', '6.4e+4', f'must be <= {MAX_ABS_TORQUE_NM}'),
    ('initial_nm', '.nan', 'must be finite'),
    ('sample_period_s', '0.0', 'must be > 0.0'),
    ('profile', 'rampe', "must be one of ['ramp', 'step', 'trapezoid', 'sine']"),
    ('final_n', '64.0', 'unknown parameter'),
])
def test_profile_fields_are_bounded(tmp_path, field, value, fragment):
    msg = error_of(scenario_file(tmp_path, profile=f'{{profile: ramp, {field}: {value}}}'))
    assert f'scenario.proposed.rear_left.{field}: {fragment}' in msg


def test_every_limit_leaves_the_paper_values_valid():
    for p in (Profile(), Profile(profile='sine'), Profile(profile='trapezoid', hold_s=5.0)):
        t = Trajectory.from_profile(p)
        assert all(math.isfinite(v) for v in t.values_nm)


def test_the_command_line_check_prints_the_name_or_one_line(tmp_path):
    ok = subprocess.run([sys.executable, '-m', 'rgiwm_control.reference', str(CONFIG)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and ok.stdout == 'paper_start\n', ok.stderr
    bad = subprocess.run([sys.executable, '-m', 'rgiwm_control.reference',
                          str(scenario_file(tmp_path, name='../../escape'))],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count('\n') == 1 and not bad.stdout
    assert 'scenario.name: must match' in bad.stderr and 'Traceback' not in bad.stderr
