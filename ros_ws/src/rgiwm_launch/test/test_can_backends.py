"""The CAN path's backends of the launcher (lab, car): graphs, parameter files, bus checks.
In-process, no ROS."""

from pathlib import Path

import pytest
import yaml

from rgiwm_launch.checks import CheckError, check_can_bus, check_torque_limits
from rgiwm_launch.graph import (BACKENDS, CAN_BRIDGE_NODE, FAKE_CAR_NODE, CanConfig, RunConfig,
                                bridge_params_text, controller_node, fake_car_params_text)
from rgiwm_launch.policy import EXIT_BAD_INPUT, refusal_failure

SRC = Path(__file__).resolve().parents[2]
SCENARIO = SRC / 'rgiwm_control' / 'config' / 'paper_start.yaml'
PLANT = SRC / 'rgiwm_sim' / 'config' / 'plant.yaml'
CONTROLLER = SRC / 'rgiwm_control' / 'config' / 'controller.yaml'
BRIDGE_YAML = SRC / 'rgiwm_can_bridge' / 'config' / 'can_bridge.yaml'
CAR_YAML = SRC / 'rgiwm_lab' / 'config' / 'fake_car.yaml'
WHEELS = ('rear_left', 'rear_right')


def _run(tmp_path):
    return RunConfig(method='proposed', scenario_file=SCENARIO, plant_file=PLANT,
                     controller_file=CONTROLLER, duration_s=1.5, scenario_name='paper_start',
                     wheels=WHEELS, bag=tmp_path / 'bag')


def _graph(tmp_path, backend):
    can = CanConfig(bridge_params=tmp_path / 'b.yaml',
                    car_params=tmp_path / 'c.yaml' if backend == 'lab' else None)
    return BACKENDS[backend](_run(tmp_path), lambda pkg, exe: f'/bin/{pkg}/{exe}', can)


@pytest.mark.parametrize('backend', ['lab', 'car'])
def test_every_recorded_topic_has_its_publisher_and_the_stop_order(tmp_path, backend):
    g = _graph(tmp_path, backend)
    nodes = {p.node for p in g.processes}
    for topic in g.recorder_topics:
        if topic == '/emergency_stop':   # the operator's: recorded, never an expected publisher
            assert topic not in g.publishers
            continue
        pubs = g.publishers[topic]
        assert pubs and set(pubs) <= nodes, topic
    assert g.publishers['/rear_left/encoders'] == {CAN_BRIDGE_NODE: 1}
    assert g.publishers['/clock'] == {} and g.publishers['/sim/diagnostics'] == {}
    assert '/can_bridge/diagnostics' in g.recorder_topics
    rank = {p.name: p.stop_rank for p in g.processes}
    if backend == 'lab':      # the fake car first (the torque goes with it), the bridge late
        assert rank['reference'] < rank['controller_rear_left'] < rank['can_bridge'] \
            < rank['recorder']
    else:                     # the car: the bridge first (zero torque from its signal on)
        assert rank['can_bridge'] < rank['reference'] < rank['controller_rear_left'] \
            < rank['recorder']
        assert [p.name for p in g.processes if p.stop_rank == rank['can_bridge']] == \
            ['can_bridge']
    assert [p.name for p in g.processes][:2] == ['recorder', 'can_bridge']
    assert g.armed_on == {controller_node(w): f'/{w}/encoders' for w in WHEELS}
    # the controllers get the scenario (its pre-meshing phase), as in the simulator's graph
    for w in WHEELS:
        argv = g.process(f'controller_{w}').argv
        assert argv[argv.index('--scenario-file') + 1] == str(SCENARIO)
    ref = g.process('reference')
    if backend == 'lab':
        assert [p.name for p in g.processes if p.driver] == ['fake_car']
        assert rank['fake_car'] < rank['reference'] and g.run_for_s is None
        assert '/fake_car/diagnostics' in g.recorder_topics
        assert g.publishers['/rear_left/ground_truth'] == {FAKE_CAR_NODE: 1}
        assert 'use_sim_time:=true' in ref.argv
    else:
        assert not any(p.driver for p in g.processes) and g.run_for_s == 1.5
        assert g.publishers['/rear_left/ground_truth'] == {}      # the car has none
        assert not any('ground_truth' in t for t in g.recorder_topics)
        assert 'use_sim_time:=false' in ref.argv


def test_parameter_files_of_a_run():
    bridge = yaml.safe_load(BRIDGE_YAML.read_text())
    lock = bridge_params_text(bridge, 'udp_multicast', '239.74.163.9', 'lockstep', True, 0.001,
                              0.0)['can_bridge']['ros__parameters']
    assert lock['bus'] == {'interface': 'udp_multicast', 'channel': '239.74.163.9', 'bitrate': 0}
    assert lock['time_source']['mode'] == 'lockstep' and \
        lock['time_source']['stamp_epoch'] == 'zero'
    assert lock['safety']['recovery_good_commands_n'] == 1
    assert lock['encoders_before_commands_s'] == 0.0
    rt = bridge_params_text(bridge, 'udp_multicast', '239.74.163.9', 'realtime', True, 0.001,
                            0.0)['can_bridge']['ros__parameters']
    assert rt['safety']['recovery_good_commands_n'] == 10       # the car's rule in real time
    car = bridge_params_text(bridge, 'socketcan', 'can1', 'lockstep', False, 0.001,
                             2.0)['can_bridge']['ros__parameters']
    assert car['time_source']['mode'] == 'realtime'              # never virtual on the car
    assert car['time_source']['stamp_epoch'] == 'wall'
    assert car['bus'] == {'interface': 'socketcan', 'channel': 'can1', 'bitrate': 1000000}
    assert car['encoders_before_commands_s'] == 2.0
    assert bridge['can_bridge']['ros__parameters']['bus']['channel'] == 'can0'   # not mutated
    fc = fake_car_params_text(yaml.safe_load(CAR_YAML.read_text()), 'udp_multicast',
                              '239.74.163.9', 0.002)['fake_car']['ros__parameters']
    assert fc['bus']['channel'] == '239.74.163.9' and fc['period_s'] == 0.002


def test_can_bus_checks(tmp_path):
    net = tmp_path / 'net'
    (net / 'can0').mkdir(parents=True)
    (net / 'can0' / 'flags').write_text('0x80\n')               # down
    (net / 'can1').mkdir()
    (net / 'can1' / 'flags').write_text('0xc1\n')               # up
    (net / 'can1' / 'mtu').write_text('72\n')                  # CAN FD capable
    check_can_bus('socketcan', 'can1', False, net)
    (net / 'can2').mkdir()
    (net / 'can2' / 'flags').write_text('0xc1\n')               # up, but classic CAN only
    (net / 'can2' / 'mtu').write_text('16\n')
    with pytest.raises(CheckError, match=r'CAN interface can2 is not CAN FD capable \(MTU 16, '
                       r'CAN FD needs 72.*dbitrate 2000000 fd on'):
        check_can_bus('socketcan', 'can2', False, net)
    (net / 'can2' / 'mtu').unlink()                              # MTU unreadable: refused too
    with pytest.raises(CheckError, match=r'can2 is not CAN FD capable \(MTU unknown'):
        check_can_bus('socketcan', 'can2', False, net)
    with pytest.raises(CheckError, match='CAN interface can0 is down'):
        check_can_bus('socketcan', 'can0', False, net)
    with pytest.raises(CheckError, match='CAN interface can7 does not exist'):
        check_can_bus('socketcan', 'can7', False, net)
    with pytest.raises(CheckError, match='unknown python-can interface'):
        check_can_bus('bogus', 'x', False, net)
    with pytest.raises(CheckError, match='multicast group'):
        check_can_bus('udp_multicast', '10.1.2.3', True, net)
    check_can_bus('udp_multicast', '239.74.163.2', False, net)
    with pytest.raises(CheckError, match="not a car's bus"):
        check_can_bus('virtual', 'x', False, net)
    check_can_bus('virtual', 'x', True, net)


def test_the_bridge_exit_code_for_a_foreign_publisher_is_the_launchers(tmp_path):
    from rgiwm_can_bridge.node import EXIT_FOREIGN_PUBLISHER
    from rgiwm_launch import policy
    assert EXIT_FOREIGN_PUBLISHER == policy.EXIT_FOREIGN_PUBLISHER
    log = tmp_path / 'can_bridge.log'
    log.write_text('[ERROR] ... FOREIGN PUBLISHER ...\nerror: can_bridge: a foreign publisher was '
                   'seen on the torque commands of rear_left (...); exit code 5\n')
    for f in (policy.stop_failure('can_bridge', 5, str(log), killed=False),
              policy.foreign_exit_failure('can_bridge', str(log))):
        assert f.code == 5 and f.process == 'can_bridge'
        assert f.line.startswith('can_bridge saw a foreign publisher: can_bridge: a foreign '
                                 'publisher was seen on the torque commands of rear_left')
    assert policy.stop_failure('can_bridge', 5, str(log), killed=True).code == 4


def test_a_refusal_is_exit_2_with_the_process_own_line(tmp_path):
    log = tmp_path / 'can_bridge.log'
    log.write_text('[INFO] ...\nerror: can_bridge: refusing to start: no encoder samples\n')
    f = refusal_failure('can_bridge', str(log))
    assert f.code == EXIT_BAD_INPUT
    assert f.line == 'can_bridge refused to run: can_bridge: refusing to start: no encoder samples'


def test_the_shipped_torque_limits_nest_and_a_looser_controller_is_refused():
    """controller <= bridge <= inverter, read from the shipped files; then each violation."""
    from rgiwm_can_bridge.params import load_bridge_params, load_fake_car_params
    from rgiwm_control.design import load_controller_params
    tc = load_controller_params(CONTROLLER).motor_torque_limit_nm
    tb = load_bridge_params(BRIDGE_YAML).safety.max_abs_torque_nm
    ti = load_fake_car_params(CAR_YAML).inverter_max_abs_torque_nm
    check_torque_limits(CONTROLLER, tc, BRIDGE_YAML, tb, CAR_YAML, ti)
    assert tc <= tb <= ti
    with pytest.raises(CheckError, match=r'controller.motor_torque_limit_nm = 200 N m exceeds '
                       r'.*safety.max_abs_torque_nm = 100 N m'):
        check_torque_limits(CONTROLLER, 200.0, BRIDGE_YAML, 100.0)
    with pytest.raises(CheckError, match=r'safety.max_abs_torque_nm = 160 N m exceeds .*'
                       r'inverter_max_abs_torque_nm = 150 N m'):
        check_torque_limits(CONTROLLER, 100.0, BRIDGE_YAML, 160.0, CAR_YAML, 150.0)
    check_torque_limits(CONTROLLER, 100.0, BRIDGE_YAML, 100.0)      # equal is allowed
