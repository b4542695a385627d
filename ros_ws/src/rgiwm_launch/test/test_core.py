"""The launcher's core, in-process: arguments, expected publishers, exit policy, domain
allocation, cross-file checks, and the runner's supervision with plain (non-ROS) processes and a
fake graph view."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from rgiwm_bags.bagwriter import default_topics
from rgiwm_control.design import METHODS as CONTROL_METHODS
from rgiwm_common import ParameterError

from rgiwm_launch import cliargs, domain, policy
from rgiwm_launch.checks import (BacklashSource, CheckError, check_backlash, check_run_files,
                                 load_run_files)
from rgiwm_launch.graph import (RECORDER_NODE, SIM_NODE, Graph, ProcessSpec, RunConfig,
                                controller_node, sim_graph)
from rgiwm_launch.runner import Runner

SRC = Path(__file__).resolve().parents[2]
SCENARIO = SRC / 'rgiwm_control/config/paper_start.yaml'
PLANT = SRC / 'rgiwm_sim/config/plant.yaml'
CONTROLLER = SRC / 'rgiwm_control/config/controller.yaml'
WHEELS = ('rear_left', 'rear_right')


# --- arguments ------------------------------------------------------------------------------

@pytest.mark.parametrize('text', ['-1', 'nan', '0', 'inf', '-inf', 'abc', '', '600.001', '1e9'])
def test_bad_durations_name_the_argument_and_the_range(text):
    with pytest.raises(cliargs.ArgumentError, match=r'^--duration: .*0 < duration <= 600'):
        cliargs.parse_duration(text)


def test_good_durations():
    assert cliargs.parse_duration('0.5') == 0.5
    assert cliargs.parse_duration('600') == 600.0


def test_methods_are_the_control_packages_methods():
    assert set(cliargs.METHODS) == set(CONTROL_METHODS)
    assert cliargs.parse_methods('conventional proposed') == ('conventional', 'proposed')
    assert cliargs.parse_methods('proposed,conventional') == ('proposed', 'conventional')
    for bad in ('bogus', 'proposed bogus', '', 'proposed proposed'):
        with pytest.raises(cliargs.ArgumentError, match=r'^--methods: .*known: proposed, '
                                                        r'conventional'):
            cliargs.parse_methods(bad)


def test_cliargs_main_is_one_line_and_exit_2(capsys):
    assert cliargs.main(['--duration', 'nan', '--methods', 'proposed']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('sim.sh: --duration:')
    assert cliargs.main(['--methods', 'proposed', '--duration', '3']) == 0
    assert cliargs.main(['--env-domain-id', '102']) == 2
    assert 'RGIWM_SIM_DOMAIN_ID: must be an integer 0..101' in capsys.readouterr().err


# --- the graph --------------------------------------------------------------------------------

def _run(tmp_path, **kw) -> RunConfig:
    values = dict(method='proposed', scenario_file=SCENARIO, plant_file=PLANT,
                  controller_file=CONTROLLER, duration_s=1.0, scenario_name='paper_start',
                  wheels=WHEELS, bag=tmp_path / 'bag')
    values.update(kw)
    return RunConfig(**values)


#: characters that rcl's YAML reading of ``-p name:=VALUE`` would change or cut
ODD_DIRS = ('a: b', 'c #d', "q'uo\"te", 'sp ace', 'ünï', '[x]{y}, z', '*&!%@`')


@pytest.mark.parametrize('odd', ODD_DIRS)
def test_every_file_reaches_its_node_as_a_plain_argument(tmp_path, odd):
    """Each file a node takes is one argv element, verbatim, after its flag and before
    --ros-args; nothing after --ros-args names a file (rcl would parse it as YAML)."""
    from rgiwm_launch.graph import CanConfig, lab_graph
    d = tmp_path / odd
    run = _run(tmp_path, scenario_file=d / 's.yaml', plant_file=d / 'p.yaml',
               controller_file=d / 'c.yaml')
    can = CanConfig(bridge_params=d / 'b.yaml', car_params=d / 'f.yaml')
    exe = lambda pkg, name: f'/bin/{pkg}/{name}'   # noqa: E731
    want = {'sim': {'--params-file': run.plant_file},
            'reference': {'--params-file': run.scenario_file},
            'controller_rear_left': {'--params-file': run.controller_file,
                                     '--scenario-file': run.scenario_file},
            'can_bridge': {'--params-file': can.bridge_params},
            'fake_car': {'--params-file': can.car_params, '--plant': run.plant_file}}
    seen = set()
    for graph in (sim_graph(run, exe), lab_graph(run, exe, can)):
        for p in graph.processes:
            ros = p.argv.index('--ros-args') if '--ros-args' in p.argv else len(p.argv)
            assert not any(odd in a for a in p.argv[ros:]), p.argv
            for flag, path in want.get(p.name, {}).items():
                i = p.argv.index(flag)
                assert i < ros and p.argv[i + 1] == str(path), p.argv
                seen.add(p.name)
    assert seen == set(want)


def test_sim_graph_every_recorded_topic_has_its_publishers(tmp_path):
    graph = sim_graph(_run(tmp_path), lambda pkg, exe: f'/bin/{pkg}/{exe}')
    recorded = {t.name for t in default_topics(WHEELS)}
    assert set(graph.recorder_topics) == recorded
    assert set(graph.publishers) == recorded
    nodes = {p.node for p in graph.processes}
    for topic, pubs in graph.publishers.items():
        assert pubs and set(pubs) <= nodes, topic
    assert graph.publishers['/rear_left/motor_torque_command'] == {
        controller_node('rear_left'): 1}
    assert graph.publishers['/rear_right/encoders'] == {SIM_NODE: 1}
    # start order: recorder first, simulator (the driver) last; stop order: simulator first,
    # controllers before the recorder
    names = [p.name for p in graph.processes]
    assert names == ['recorder', 'reference', 'controller_rear_left', 'controller_rear_right',
                     'sim']
    rank = {p.name: p.stop_rank for p in graph.processes}
    assert rank['sim'] < rank['reference'] < rank['controller_rear_left'] < rank['recorder']
    assert [p.name for p in graph.processes if p.driver] == ['sim']
    sim = graph.process('sim')
    assert 'duration_s:=1.0' in sim.argv and 'expected_recorders:=1' in sim.argv
    ctl = graph.process('controller_rear_right')
    assert '__ns:=/rear_right' in ctl.argv and 'expected_recorders:=1' in ctl.argv


# --- foreign publishers -----------------------------------------------------------------------

EXPECTED = {'/rear_left/motor_torque_command': {'/rear_left/rgiwm_controller': 1},
            '/clock': {'/rgiwm_sim': 1}}


def test_expected_publishers_are_not_foreign():
    observed = {'/rear_left/motor_torque_command': ['/rear_left/rgiwm_controller'],
                '/clock': ['/rgiwm_sim']}
    assert policy.foreign_publishers(EXPECTED, observed) == []
    # not all up yet: fine
    assert policy.foreign_publishers(EXPECTED, {'/clock': []}) == []


def test_a_foreign_node_is_named_with_the_topic_and_how_to_separate_runs():
    observed = {'/rear_left/motor_torque_command': ['/rear_left/rgiwm_controller', '/talker']}
    found = policy.foreign_publishers(EXPECTED, observed)
    assert [(f.topic, f.node) for f in found] == [('/rear_left/motor_torque_command', '/talker')]
    failure = policy.foreign_failure(found, 42)
    assert failure.code == policy.EXIT_FOREIGN_PUBLISHER == 5
    assert 'foreign publisher on /rear_left/motor_torque_command: node /talker' in failure.line
    assert 'ROS domain 42' in failure.line and 'own ROS domain' in failure.line
    assert '\n' not in failure.line


def test_a_second_run_with_the_same_node_names_is_foreign():
    observed = {'/clock': ['/rgiwm_sim', '/rgiwm_sim']}
    found = policy.foreign_publishers(EXPECTED, observed)
    assert [(f.node, f.count, f.expected) for f in found] == [('/rgiwm_sim', 2, 1)]
    assert 'another run with the same node names' in policy.foreign_failure(found, 7).line


def test_before_start_every_publisher_is_foreign():
    observed = {'/clock': ['/rgiwm_sim']}
    assert policy.foreign_publishers(EXPECTED, observed, running=[])[0].node == '/rgiwm_sim'
    assert policy.foreign_publishers(EXPECTED, observed, running=['/rgiwm_sim']) == []


# --- exit codes -------------------------------------------------------------------------------

def test_exit_policy():
    f = policy.driver_failure('sim', 3, '/l/sim.log')
    assert f.code == 3 and f.line == 'sim failed (exit code 3); log: /l/sim.log'
    assert policy.driver_failure('sim', -signal.SIGKILL, 'x').code == policy.EXIT_PROCESS_FAILED
    f = policy.process_failure('recorder', -9, '/l/recorder.log', 'during the run')
    assert f.code == 4
    assert f.line == ('recorder ended unexpectedly during the run (killed by SIGKILL); the run '
                      'was stopped; log: /l/recorder.log')
    assert policy.stop_failure('recorder', 1, 'x', killed=False).code == 4
    assert 'was killed' in policy.stop_failure('sim', -9, 'x', killed=True).line
    assert policy.startup_failure('the recorder did not subscribe', 60, 'x').code == 6


def test_comparison_outcome_first_failure_decides():
    from rgiwm_sim.lockstep import REJECTED_EXIT_CODE
    assert policy.EXIT_REJECTED == REJECTED_EXIT_CODE
    out = policy.comparison_outcome
    assert out([('conventional', 0, False), ('proposed', 0, False)], False) == \
        policy.ComparisonOutcome(0)
    # rejected commands: the bag is whole, the report runs
    o = out([('proposed', 7, False), ('conventional', 0, False)], False)
    assert o.report and o.rejected == ('proposed',) and not o.failed
    # the first run that failed on its own; the one it stopped (130) decides nothing
    o = out([('proposed', 3, False), ('conventional', 130, True)], False)
    assert (o.code, o.failed, o.report) == (3, 'proposed', False)
    # Ctrl-C: every run asked to stop
    o = out([('conventional', 130, True), ('proposed', 130, True)], True)
    assert (o.code, o.failed, o.report) == (130, '', False)
    # a run that failed before the Ctrl-C still decides
    o = out([('proposed', 5, False), ('conventional', 130, True)], True)
    assert (o.code, o.failed) == (5, 'proposed')


def test_the_comparison_stops_the_other_launchers_when_one_fails(tmp_path):
    from rgiwm_launch.compare import Supervisor
    mark = tmp_path / 'stopped'
    waits = ('import signal, sys, time\n'
             f'signal.signal(signal.SIGINT, lambda *_: (open({str(mark)!r}, "w").close(), '
             'sys.exit(130)))\n'
             f'open({str(mark)!r} + ".up", "w").close()\n'
             'time.sleep(120)\nsys.exit(0)\n')
    fails = ('import os, sys, time\n'     # once the other one's handler is in place
             f'while not os.path.exists({str(mark)!r} + ".up"):\n    time.sleep(0.01)\n'
             'sys.exit(3)\n')
    sup = Supervisor(poll_s=0.01)
    sup.start('conventional', [sys.executable, '-c', waits])
    sup.start('proposed', [sys.executable, '-c', fails])
    sup.wait()
    assert sup.ended == [('proposed', 3, False), ('conventional', 130, True)]
    assert mark.is_file()
    assert policy.comparison_outcome(sup.ended, False).failed == 'proposed'


def test_bag_problem():
    wrote = {'received': 5, 'written': 5}
    good = {'closed_cleanly': True, 'topics': {'/rear_left/encoders': wrote}}
    assert policy.bag_problem(good, ['/rear_left/encoders']) == ''
    assert 'no run.yaml' in policy.bag_problem(None, [])
    assert 'closed_cleanly' in policy.bag_problem({'topics': {}}, [])
    lost = {'closed_cleanly': True, 'topics': {'/a': {'received': 5, 'written': 3}}}
    assert policy.bag_problem(lost, []) == 'run.yaml: /a: received 5 but wrote 3'
    empty = {'closed_cleanly': True, 'topics': {'/rear_left/encoders': {'received': 0,
                                                                        'written': 0}}}
    assert 'no message written' in policy.bag_problem(empty, ['/rear_left/encoders'])


# --- domain per run ---------------------------------------------------------------------------

def test_concurrent_allocations_never_share_a_domain(tmp_path):
    leases = [domain.allocate(tmp_path) for _ in range(5)]
    ids = [lease.domain_id for lease in leases]
    assert ids == list(range(domain.FIRST, domain.FIRST + 5))
    leases[1].release()
    again = domain.allocate(tmp_path)
    assert again.domain_id == domain.FIRST + 1
    for lease in leases + [again]:
        lease.release()


def test_a_lock_held_by_another_process_is_skipped_and_dies_with_it(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, time\n'
         'sys.path.insert(0, sys.argv[2])\n'
         'from rgiwm_launch import domain\n'
         'from pathlib import Path\n'
         'lease = domain.allocate(Path(sys.argv[1]))\n'
         'print(lease.domain_id, flush=True)\n'
         'time.sleep(60)\n', str(tmp_path), str(Path(__file__).resolve().parents[1])],
        stdout=subprocess.PIPE, text=True)
    try:
        assert int(holder.stdout.readline()) == domain.FIRST
        mine = domain.allocate(tmp_path)
        assert mine.domain_id == domain.FIRST + 1
        explicit = domain.claim(domain.FIRST, tmp_path)
        assert explicit.fd is None and explicit.held_by == str(holder.pid)
    finally:
        holder.kill()
        holder.wait()
    assert domain.allocate(tmp_path).domain_id == domain.FIRST   # the kernel dropped its lock
    mine.release()


def test_no_free_domain(tmp_path):
    leases = [domain.allocate(tmp_path, first=10, last=11) for _ in range(2)]
    with pytest.raises(domain.DomainError, match='no free ROS domain ID in 10..11'):
        domain.allocate(tmp_path, first=10, last=11)
    for lease in leases:
        lease.release()


# --- cross-file checks ------------------------------------------------------------------------

def _edited(src: Path, dst: Path, section: str, edit) -> Path:
    doc = yaml.safe_load(src.read_text(encoding='utf-8'))
    edit(doc[section]['ros__parameters'])
    dst.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return dst


def test_the_shipped_files_agree():
    check_run_files(load_run_files(SCENARIO, PLANT, CONTROLLER), 'proposed')


def test_period_mismatch_names_both_files_and_fields(tmp_path):
    ctl = _edited(CONTROLLER, tmp_path / 'ctl.yaml', 'rgiwm_controller',
                  lambda p: p['controller'].update(control_period_s=0.002))
    with pytest.raises(CheckError) as err:
        check_run_files(load_run_files(SCENARIO, PLANT, ctl), 'proposed')
    assert str(err.value) == (f'{ctl}: controller.control_period_s = 0.002 s differs from '
                              f'{PLANT}: plant.control_period_s = 0.001 s (they must be equal)')


def test_misspelled_wheel_is_named_by_the_scenario_reader(tmp_path):
    def misspell(p):
        p['scenario']['proposed']['rear_rihgt'] = p['scenario']['proposed'].pop('rear_right')
    scen = _edited(SCENARIO, tmp_path / 's.yaml', 'rgiwm_reference', misspell)
    with pytest.raises((CheckError, ParameterError)) as err:
        check_run_files(load_run_files(scen, PLANT, CONTROLLER), 'proposed')
    assert str(err.value) == (f'{scen}: scenario.proposed.rear_rihgt: unknown wheel '
                              '(known: rear_left, rear_right)')


def test_scenario_without_a_wheel_of_the_plant_names_both_files(tmp_path):
    scen = _edited(SCENARIO, tmp_path / 's.yaml', 'rgiwm_reference',
                   lambda p: p['scenario']['proposed'].pop('rear_right'))
    with pytest.raises(CheckError) as err:
        check_run_files(load_run_files(scen, PLANT, CONTROLLER), 'proposed')
    msg = str(err.value)
    assert msg.startswith(f'{scen}: scenario.proposed names wheels [rear_left], '
                          f'{PLANT}: plant.wheel_names is [rear_left, rear_right]'), msg
    assert 'missing: rear_right' in msg


def test_scenario_without_the_method(tmp_path):
    scen = _edited(SCENARIO, tmp_path / 's.yaml', 'rgiwm_reference',
                   lambda p: p['scenario'].pop('conventional'))
    files = load_run_files(scen, PLANT, CONTROLLER)
    check_run_files(files, 'proposed')
    with pytest.raises(CheckError, match=r'scenario\.conventional: no profiles for the method'):
        check_run_files(files, 'conventional')


def test_scenario_name_that_escapes_the_bags_dir(tmp_path):
    scen = _edited(SCENARIO, tmp_path / 's.yaml', 'rgiwm_reference',
                   lambda p: p['scenario'].update(name='../../etc'))
    with pytest.raises((CheckError, ParameterError), match=r"scenario\.name: must match "):
        check_run_files(load_run_files(scen, PLANT, CONTROLLER), 'proposed')


def test_backlash_widths_agree_where_two_files_name_one(tmp_path):
    plant = BacklashSource(Path('plant.yaml'), 'plant.{wheel}.backlash_width_rad',
                           {'rear_left': 0.0366, 'rear_right': 0.0366})
    same = BacklashSource(Path('car.yaml'), 'car.{wheel}.backlash_rad', {'rear_left': 0.0366})
    check_backlash([plant, same])
    other = BacklashSource(Path('car.yaml'), 'car.{wheel}.backlash_rad', {'rear_right': 0.05})
    with pytest.raises(CheckError) as err:
        check_backlash([plant, other])
    assert str(err.value) == ('plant.yaml: plant.rear_right.backlash_width_rad = 0.0366 rad '
                              'differs from car.yaml: car.rear_right.backlash_rad = 0.05 rad '
                              '(wheel rear_right)')


def test_a_bad_field_in_one_file_is_reported_by_its_reader(tmp_path):
    plant = _edited(PLANT, tmp_path / 'p.yaml', 'rgiwm_sim',
                    lambda p: p['plant'].update(control_period_s=-1.0))
    with pytest.raises(CheckError, match=r'plant\.control_period_s: must be >= 0.0001'):
        load_run_files(SCENARIO, plant, CONTROLLER)


# --- the runner, with plain processes ---------------------------------------------------------

class FakeView:
    """The recorder subscribes to everything at once; publishers as the test sets them."""

    def __init__(self, graph: Graph) -> None:
        self.graph = graph
        self.pubs: dict[str, list[str]] = {}

    def publishers(self, topic):
        return list(self.pubs.get(topic, []))

    def subscriptions(self, topic):
        return [RECORDER_NODE]


def _proc(name: str, node: str, rank: int, code: str, order: Path, driver: bool = False):
    """A python process that appends '<name>' to ``order`` on SIGINT and exits 0; it creates
    ``<order>.<name>.up`` once its handler is in place, and the driver waits for the others'."""
    up = f'{order}.{name}.up'
    wait = ''
    if driver:
        wait = ('import glob\n'
                f'while len(glob.glob({str(order)!r} + ".*.up")) < 4:\n    time.sleep(0.01)\n')
    script = ('import signal, sys, time\n'
              f'def stop(*_):\n    open({str(order)!r}, "a").write({name!r} + "\\n"); '
              'sys.exit(0)\n'
              'signal.signal(signal.SIGINT, stop)\n'
              f'open({up!r}, "w").close()\n' + wait + code)
    return ProcessSpec(name, (sys.executable, '-c', script), node, rank, driver=driver,
                       stop_timeout_s=10.0)


_ALL_UP = ('import glob\nwhile len(glob.glob({order!r} + ".*.up")) < 4:\n'
           '    time.sleep(0.01)\n')


def _when_all_up(order: Path, action) -> threading.Thread:
    """Run ``action`` in a thread once the four fake processes have their handlers."""
    def run():
        while len(list(order.parent.glob(order.name + '.*.up'))) < 4:
            time.sleep(0.01)
        action()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _graph(order: Path, driver_code: str, recorder_code: str = 'time.sleep(120)') -> Graph:
    procs = (
        _proc('recorder', RECORDER_NODE, 3, recorder_code, order),
        _proc('reference', '/rgiwm_reference', 1, 'time.sleep(120)', order),
        _proc('controller_rear_left', '/rear_left/rgiwm_controller', 2, 'time.sleep(120)', order),
        _proc('sim', SIM_NODE, 0, driver_code, order, driver=True),
    )
    return Graph('test', procs, EXPECTED, RECORDER_NODE, ('/clock',))


def _runner(tmp_path, graph, **kw):
    view = FakeView(graph)
    return Runner(graph, tmp_path / 'logs', dict(__import__('os').environ), view, 42,
                  err=open(tmp_path / 'err.txt', 'w'), check_period_s=0.05, poll_s=0.01,
                  **kw), view


def test_normal_end_stops_in_order_controllers_before_recorder(tmp_path):
    order = tmp_path / 'order'
    runner, _ = _runner(tmp_path, _graph(order, 'time.sleep(0.5)'))
    assert runner.run() is None
    assert order.read_text().split() == ['reference', 'controller_rear_left', 'recorder']
    assert (tmp_path / 'logs' / 'sim.log').is_file()


def test_driver_code_passes_through(tmp_path):
    order = tmp_path / 'order'
    runner, _ = _runner(tmp_path, _graph(order, 'print("error: rejected"); sys.exit(3)'))
    failure = runner.run()
    assert failure.code == 3 and failure.process == 'sim'
    assert failure.line == f'sim failed (exit code 3); log: {tmp_path / "logs" / "sim.log"}'
    assert 'error: rejected' in (tmp_path / 'logs' / 'sim.log').read_text()
    assert order.read_text().split() == ['reference', 'controller_rear_left', 'recorder']


def test_a_recorder_that_dies_ends_the_run(tmp_path):
    order = tmp_path / 'order'
    graph = _graph(order, 'time.sleep(120)',
                   recorder_code=f'{_ALL_UP.format(order=str(order))}sys.exit(1)')
    runner, _ = _runner(tmp_path, graph)
    failure = runner.run()
    assert failure.code == policy.EXIT_PROCESS_FAILED and failure.process == 'recorder'
    assert failure.line.startswith('recorder ended unexpectedly')
    assert '(exit code 1)' in failure.line
    # the simulator is stopped first, then the rest; the recorder is not stopped twice
    assert order.read_text().split() == ['sim', 'reference', 'controller_rear_left']
    assert runner.later == []


def test_a_foreign_publisher_ends_the_run(tmp_path):
    order = tmp_path / 'order'
    graph = _graph(order, 'time.sleep(120)')
    runner, view = _runner(tmp_path, graph)
    timer = _when_all_up(order, lambda: view.pubs.update(
        {'/rear_left/motor_torque_command': ['/rear_left/rgiwm_controller', '/intruder']}))
    failure = runner.run()
    timer.join()
    assert failure.code == 5
    assert 'foreign publisher on /rear_left/motor_torque_command: node /intruder' in failure.line
    assert order.read_text().split() == ['sim', 'reference', 'controller_rear_left', 'recorder']


def test_a_foreign_publisher_before_the_start_starts_nothing_but_the_check(tmp_path):
    order = tmp_path / 'order'
    graph = _graph(order, 'time.sleep(120)')
    runner, view = _runner(tmp_path, graph)
    view.pubs['/clock'] = ['/rgiwm_sim']   # a simulator left running on this domain
    failure = runner.run()
    assert failure.code == 5 and 'foreign publisher on /clock: node /rgiwm_sim' in failure.line
    assert runner.running == [] and not order.exists()


def test_interrupt_stops_in_order(tmp_path):
    order = tmp_path / 'order'
    runner, _ = _runner(tmp_path, _graph(order, 'time.sleep(120)'))
    _when_all_up(order, runner.stop_event.set)
    failure = runner.run()
    assert failure.code == 130
    assert order.read_text().split() == ['sim', 'reference', 'controller_rear_left', 'recorder']


def _foreign_at_stop(order: Path, graph: Graph) -> Graph:
    """``graph`` with a reference that, asked to stop, says it saw a foreign publisher and
    exits 5 (as the CAN bridge does)."""
    name = 'reference'
    script = ('import signal, sys, time\n'
              'def stop(*_):\n'
              f'    open({str(order)!r}, "a").write({name!r} + "\\n")\n'
              '    print("error: can_bridge: a foreign publisher was seen on the torque '
              'commands of rear_left", flush=True)\n'
              '    sys.exit(5)\n'
              'signal.signal(signal.SIGINT, stop)\n'
              f'open({str(order) + ".reference.up"!r}, "w").close()\n'
              'time.sleep(120)')
    spec = ProcessSpec(name, (sys.executable, '-c', script), '/rgiwm_reference', 1,
                       stop_timeout_s=10.0)
    return Graph('test', (graph.processes[0], spec, *graph.processes[2:]), EXPECTED,
                 RECORDER_NODE, ('/clock',))


def test_a_foreign_publisher_reported_at_the_stop_outranks_the_interrupt(tmp_path):
    order = tmp_path / 'order'
    runner, _ = _runner(tmp_path, _foreign_at_stop(order, _graph(order, 'time.sleep(120)')))
    _when_all_up(order, runner.stop_event.set)
    failure = runner.run()
    assert failure.code == policy.EXIT_FOREIGN_PUBLISHER and failure.process == 'reference'
    assert failure.line.startswith('reference saw a foreign publisher: can_bridge: a foreign '
                                   'publisher was seen on the torque commands of rear_left')
    assert [f.code for f in runner.later] == [130]
    assert order.read_text().split() == ['sim', 'reference', 'controller_rear_left', 'recorder']


def test_a_foreign_publisher_reported_at_the_stop_fails_a_normal_end(tmp_path):
    order = tmp_path / 'order'
    runner, _ = _runner(tmp_path, _foreign_at_stop(order, _graph(order, 'time.sleep(0.5)')))
    failure = runner.run()
    assert failure.code == policy.EXIT_FOREIGN_PUBLISHER and runner.later == []


def test_a_process_that_ignores_sigint_is_killed_and_reported(tmp_path):
    order = tmp_path / 'order'
    graph = _graph(order, 'time.sleep(0.3)')
    stubborn = ProcessSpec('reference', (sys.executable, '-c',
                                         'import signal, time\n'
                                         'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                                         f'open({str(order) + ".reference.up"!r}, "w").close()\n'
                                         'time.sleep(120)'),
                           '/rgiwm_reference', 1, stop_timeout_s=0.5)
    graph = Graph('test', (graph.processes[0], stubborn, *graph.processes[2:]), EXPECTED,
                  RECORDER_NODE, ('/clock',))
    runner, _ = _runner(tmp_path, graph)
    failure = runner.run()
    assert failure.code == 4 and failure.line.startswith(
        'reference did not stop after SIGINT and was killed')
    assert order.read_text().split() == ['controller_rear_left', 'recorder']



def test_a_publisher_whose_node_is_not_known_yet_is_not_judged():
    observed = {'/clock': [policy.UNKNOWN_NODE, '/rgiwm_sim']}
    assert policy.foreign_publishers(EXPECTED, observed) == []
    assert policy.unidentified_topics(observed) == ['/clock']


def test_a_publisher_that_stays_unidentified_is_foreign(tmp_path):
    order = tmp_path / 'order'
    runner, view = _runner(tmp_path, _graph(order, 'time.sleep(120)'), unknown_grace_s=0.3)
    # appears once every fake process is up, and stays unknown
    _when_all_up(order, lambda: view.pubs.update({'/clock': ['/rgiwm_sim', policy.UNKNOWN_NODE]}))
    failure = runner.run()
    assert failure.code == 5
    assert failure.line.startswith('foreign publisher on /clock: a DDS writer whose ROS node '
                                   'stayed unknown for 0.3 s, ROS domain 42')


def test_a_publisher_identified_within_the_grace_period_is_fine(tmp_path):
    order = tmp_path / 'order'
    graph = _graph(order, f'{_ALL_UP.format(order=str(order))}time.sleep(1.0)')
    runner, view = _runner(tmp_path, graph, unknown_grace_s=30.0)
    view.pubs['/clock'] = [policy.UNKNOWN_NODE]
    _when_all_up(order, lambda: view.pubs.update({'/clock': ['/rgiwm_sim']}))
    assert runner.run() is None


def test_a_controller_that_does_not_arm_fails_the_start_up(tmp_path):
    order = tmp_path / 'order'
    base = _graph(order, 'time.sleep(120)')
    graph = Graph('test', base.processes, EXPECTED, RECORDER_NODE, ('/clock',),
                  armed_on={'/rear_left/rgiwm_controller': '/rear_left/encoders'})
    runner, _ = _runner(tmp_path, graph, ready_timeout_s=0.3)   # the fake never subscribes
    failure = runner.run()
    assert failure.code == policy.EXIT_STARTUP == 6
    assert failure.line == ('start-up: /rear_left/rgiwm_controller did not arm (no subscription '
                            'on /rear_left/encoders) within 0.3 s; log: '
                            f'{tmp_path / "logs" / "controller_rear_left.log"}')
    assert failure.process == 'controller_rear_left'


def test_a_lockstep_bag_that_lost_samples_is_incomplete():
    info = {'closed_cleanly': True,
            'topics': {'/rear_left/encoders': {'received': 9998, 'written': 9998},
                       '/rear_left/ground_truth': {'received': 10001, 'written': 10001}}}
    expected = {'/rear_left/encoders': 10001, '/rear_left/ground_truth': 10001}
    problem = policy.bag_problem(info, ['/rear_left/encoders'], expected)
    assert problem == ('run.yaml: /rear_left/encoders: 9998 messages written, the run had '
                       '10001 steps (3 lost samples)')
    info['topics']['/rear_left/encoders'] = {'received': 10001, 'written': 10001}
    assert policy.bag_problem(info, ['/rear_left/encoders'], expected) == ''


def test_parse_shm_clean_counts_segments_and_ports():
    from rgiwm_launch.cli import parse_shm_clean
    assert parse_shm_clean('1 zombie ports cleaned\n193 zombie segments cleaned\n') == 194
    assert parse_shm_clean('0 zombie ports cleaned\n0 zombie segments cleaned\n') == 0
    assert parse_shm_clean('usage: fastdds ...') == 0


_PARTICIPANT = '''
import sys, time
import rclpy
from std_msgs.msg import Bool
rclpy.init()
node = rclpy.create_node('shm_zombie_probe')
pub = node.create_publisher(Bool, 'shm_zombie_probe', 10)
pub.publish(Bool(data=True))
print('up', flush=True)
time.sleep(60)
'''


def test_a_killed_participants_shared_memory_is_removed_after_the_run():
    """A SIGKILLed participant leaves its Fast DDS segment in /dev/shm; clean_fastdds_shm
    (the launcher, after every graph) removes it and only it. Needs the private namespace."""
    import os
    import socket
    if [name for _, name in socket.if_nameindex()] != ['lo']:
        pytest.skip('starts a DDS participant: only in the private namespace of scripts/test.sh')
    from rgiwm_launch.cli import clean_fastdds_shm
    shm = Path('/dev/shm')
    clean_fastdds_shm()
    before = set(os.listdir(shm))
    child = subprocess.Popen([sys.executable, '-c', _PARTICIPANT], stdout=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == 'up'
        alive = set(os.listdir(shm)) - before
        assert any(n.startswith('fastrtps_') for n in alive), alive
        assert clean_fastdds_shm() == 0            # in use: kept
        assert alive <= set(os.listdir(shm))
    finally:
        child.kill()
        child.wait()
    assert clean_fastdds_shm() >= 1
    left = set(os.listdir(shm)) & alive
    assert not any(n.startswith('fastrtps_') and not n.startswith('fastrtps_port')
                   for n in left), left


@pytest.mark.parametrize('section, field, value, fragment', [
    ('plant', 'substeps', 100000000, 'plant.substeps: must be <= 1000'),
    ('plant', 'control_period_s', 10.0, 'plant.control_period_s: must be <= 0.1'),
    ('sim', 'mode', 'fast', "sim.mode: must be one of ['lockstep', 'realtime']"),
    ('sim', 'lockstep_timeout_s', -1.0, 'sim.lockstep_timeout_s: must be >= 0.01'),
    ('sim', 'startup_timeout_s', 1e9, 'sim.startup_timeout_s: must be <= 600'),
])
def test_check_bounds_every_plant_file_field_before_any_node(tmp_path, capsys, section, field,
                                                             value, fragment):
    """rgiwm_launch check (sim.sh and lab.sh call it first): one line naming the file and the
    field, exit 2 (a plant with 10^8 substeps ran forever; mode fast and a negative lockstep
    timeout started the whole graph before the simulator refused)."""
    from rgiwm_launch import cli
    doc = yaml.safe_load(PLANT.read_text(encoding='utf-8'))
    doc['rgiwm_sim']['ros__parameters'][section][field] = value
    plant = tmp_path / 'plant.yaml'
    plant.write_text(yaml.safe_dump(doc), encoding='utf-8')
    assert cli.main(['check', '--plant', str(plant), '--methods', 'proposed']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and f'{plant}: {fragment}' in err, err


BRIDGE = SRC / 'rgiwm_can_bridge/config/can_bridge.yaml'
FAKE_CAR = SRC / 'rgiwm_lab/config/fake_car.yaml'


def _sine(p):
    p['scenario']['proposed']['rear_left'] = {'profile': 'sine', 'amplitude_nm': 1.0,
                                              'frequency_hz': 1e6, 'sample_period_s': 1e-7,
                                              'duration_s': 0.001}


@pytest.mark.parametrize('kind, edit, fragment', [
    ('scenario', _sine, 'scenario.proposed.rear_left.frequency_hz: must be <= 5000'),
    ('controller', lambda p: p['node'].update(recorder_batch_steps=1000),
     'node.recorder_batch_steps: must be <= 100'),
    ('controller', lambda p: p['controller'].update(motor_velocity_p_gain_nm_per_radps=1e9),
     'controller.motor_velocity_p_gain_nm_per_radps: must be <= 1000'),
    ('controller', lambda p: p['controller'].update(joint_torque_pi_pole_hz=1e9),
     'controller.joint_torque_pi_pole_hz: must be <= 5000'),
    ('plant', lambda p: p['plant']['wheel'].update(magic_b=1e9),
     'plant.wheel.magic_b: must be <= 100'),
    ('plant', lambda p: p['plant']['rear_right'].update(load_inertia_kgm2=1130.0),
     'plant.rear_right.load_inertia_kgm2: must be <= 100'),
    ('bridge', lambda p: p['safety'].update(command_timeout_s=5.0),
     'safety.command_timeout_s: must be <= 0.1'),
    ('car', lambda p: p.update(inverter_timeout_s=5.0), 'inverter_timeout_s: must be <= 0.1'),
])
def test_check_bounds_every_file_of_the_lab_graph_before_any_node(tmp_path, capsys, kind, edit,
                                                                  fragment):
    """rgiwm_launch check --can lab (lab.sh calls it first; sim.sh without --can): every file
    the graph reads, every section, through its reader's bounds: one line naming the file
    (the user's, not a composed copy) and the field, exit 2."""
    from rgiwm_launch import cli
    sources = {'scenario': (SCENARIO, 'rgiwm_reference'), 'plant': (PLANT, 'rgiwm_sim'),
               'controller': (CONTROLLER, 'rgiwm_controller'), 'bridge': (BRIDGE, 'can_bridge'),
               'car': (FAKE_CAR, 'fake_car')}
    files = {k: src for k, (src, _) in sources.items()}
    src, section = sources[kind]
    files[kind] = _edited(src, tmp_path / f'{kind} odd #.yaml', section, edit)
    argv = ['check', '--scenario', files['scenario'], '--plant', files['plant'],
            '--controller', files['controller'], '--methods', 'proposed',
            '--can', 'lab', 'udp_multicast', '239.74.163.2',
            '--bridge-params', files['bridge'], '--car-params', files['car']]
    assert cli.main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and f'{files[kind]}: {fragment}' in err, err


def test_check_with_the_shipped_lab_files_passes(capsys):
    from rgiwm_launch import cli
    assert cli.main(['check', '--methods', 'proposed', '--can', 'lab', 'udp_multicast',
                     '239.74.163.2']) == 0
    assert capsys.readouterr().out == 'paper_start 10\n'
