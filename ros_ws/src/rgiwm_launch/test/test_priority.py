"""The launcher's real-time priorities (rgiwm_launch.priority): the decision as a core, the
thread selection, and its application to a plain (non-ROS) child process. No ROS."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rgiwm_launch import priority as prio
from rgiwm_launch.graph import (BACKENDS, RECORDER_NODE, CanConfig, Graph, ProcessSpec,
                                RunConfig)
from rgiwm_launch.priority import FIFO_BASE, Permission, Setting, permission_from, plan
from rgiwm_launch.runner import Runner

SRC = Path(__file__).resolve().parents[2]
SCENARIO = SRC / 'rgiwm_control' / 'config' / 'paper_start.yaml'
PLANT = SRC / 'rgiwm_sim' / 'config' / 'plant.yaml'
CONTROLLER = SRC / 'rgiwm_control' / 'config' / 'controller.yaml'
WHEELS = ('rear_left', 'rear_right')
FULL = Permission(99, 'root')


def _graph(tmp_path, backend, mode='realtime'):
    run = RunConfig(method='proposed', scenario_file=SCENARIO, plant_file=PLANT,
                    controller_file=CONTROLLER, duration_s=1.5, scenario_name='paper_start',
                    wheels=WHEELS, bag=tmp_path / 'bag')
    can = CanConfig(bridge_params=tmp_path / 'b.yaml', mode=mode,
                    car_params=tmp_path / 'c.yaml' if backend == 'lab' else None)
    return BACKENDS[backend](run, lambda pkg, exe: f'/bin/{pkg}/{exe}', can)


def _by_name(settings):
    return {s.process: (s.fifo, s.nice) for s in settings}


def test_permission_root_cap_and_rlimit():
    cap = 1 << prio.CAP_SYS_NICE
    assert permission_from(0, cap, 0).max_fifo == 99
    assert permission_from(1000, cap, 0) == Permission(99, 'CAP_SYS_NICE')
    assert permission_from(1000, 0, 20) == Permission(20, 'RLIMIT_RTPRIO 20')
    assert permission_from(1000, 0, -1).max_fifo == 99
    none = permission_from(1000, 0, 0)
    assert none.max_fifo == 0 and 'not root' in none.why
    # root without CAP_SYS_NICE (a container that dropped it) is only as good as its rlimit
    assert permission_from(0, 0, 0).max_fifo == 0


def test_lab_realtime_is_layered_fake_car_bridge_controllers(tmp_path):
    settings, warning = plan(_graph(tmp_path, 'lab').processes, 'fifo', FULL)
    assert warning == ''
    got = _by_name(settings)
    assert got == {'fake_car': (FIFO_BASE + 3, 0), 'can_bridge': (FIFO_BASE + 2, 0),
                   'controller_rear_left': (FIFO_BASE + 1, 0),
                   'controller_rear_right': (FIFO_BASE + 1, 0), 'recorder': (FIFO_BASE, 0)}
    assert 'reference' not in got
    # the nodes that receive the loop's samples take their DDS data receivers along; the
    # fake car only publishes on DDS, the recorder is off the loop
    assert {s.process: s.threads for s in settings} == {
        'recorder': 'python', 'can_bridge': 'data', 'controller_rear_left': 'data',
        'controller_rear_right': 'data', 'fake_car': 'python'}


def test_car_has_the_bridge_above_the_controllers(tmp_path):
    got = _by_name(plan(_graph(tmp_path, 'car').processes, 'fifo', FULL)[0])
    assert got['can_bridge'][0] > got['controller_rear_left'][0] > 0
    assert 'fake_car' not in got and 'reference' not in got


def test_lockstep_lab_and_sim_get_nothing(tmp_path):
    assert plan(_graph(tmp_path, 'lab', mode='lockstep').processes, 'fifo', FULL) == ([], '')
    run = RunConfig(method='proposed', scenario_file=SCENARIO, plant_file=PLANT,
                    controller_file=CONTROLLER, duration_s=1.5, scenario_name='paper_start',
                    wheels=WHEELS, bag=tmp_path / 'bag2')
    sim = BACKENDS['sim'](run, lambda pkg, exe: f'/bin/{pkg}/{exe}')
    assert plan(sim.processes, 'fifo', FULL) == ([], '')


def test_none_sets_nothing(tmp_path):
    assert plan(_graph(tmp_path, 'lab').processes, 'none', FULL) == ([], '')


def test_a_low_rlimit_shifts_every_layer_down_in_order(tmp_path):
    got = _by_name(plan(_graph(tmp_path, 'lab').processes, 'fifo',
                        Permission(5, 'RLIMIT_RTPRIO 5'))[0])
    assert (got['fake_car'][0], got['can_bridge'][0], got['controller_rear_left'][0],
            got['recorder'][0]) == (5, 4, 3, 2)


@pytest.mark.parametrize('limit', [0, 3])
def test_not_permitted_is_one_warning_and_normal_priority(tmp_path, limit):
    why = f'RLIMIT_RTPRIO {limit}'
    settings, warning = plan(_graph(tmp_path, 'lab').processes, 'fifo', Permission(limit, why))
    assert warning.startswith('warning: real-time priority not permitted')
    assert why in warning and '\n' not in warning
    assert settings == []


def test_nice_needs_no_permission_and_dds_only_is_passed_on():
    spec = ProcessSpec('r', ('x',), '/r', 0, rt_rank=1, nice=5, rt_threads='dds')
    assert plan([spec], 'fifo', Permission(0, 'x'))[0] == [Setting('r', 0, 5, 'dds')]
    assert plan([spec], 'fifo', FULL)[0] == [Setting('r', FIFO_BASE, 5, 'dds')]


def test_a_bad_mode_is_refused():
    with pytest.raises(ValueError, match='none, fifo'):
        plan([], 'rr', FULL)


def test_thread_selection_python_threads_and_dds_user_data_receivers():
    # domain 60: metatraffic multicast 22400, metatraffic unicast 22410 + 2 p (even), user
    # unicast 22411 + 2 p (odd); the shared-memory watchdog, events, a non-RTPS port: never
    threads = [(100, 'python3'), (101, 'dds.udp.22412'), (102, 'dds.shm.22413'),
               (103, 'dds.ev.1'), (104, 'python3'), (105, 'dds.shm.wdog'),
               (106, 'dds.udp.22413'), (107, 'dds.shm.22400'), (108, 'dds.shm.7001'),
               (109, 'dds.asyn.0.0'), (110, 'dds.udp.7411')]
    assert prio.rt_threads(threads, 100) == [100, 104]
    assert prio.rt_threads(threads, 100, 'data') == [100, 102, 104, 106, 110]
    assert prio.rt_threads(threads, 100, 'dds') == [102, 106, 110]
    with pytest.raises(ValueError, match='python, data, dds'):
        prio.rt_threads(threads, 100, 'all')


_CHILD = '''
import ctypes, sys, threading, time
def named(name):
    ctypes.CDLL(None).prctl(15, name.encode(), 0, 0, 0)   # PR_SET_NAME
    time.sleep(60)
threading.Thread(target=named, args=('dds.udp.7400',), daemon=True).start()
threading.Thread(target=named, args=('dds.shm.7411',), daemon=True).start()
threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
time.sleep(0.2)
print('up', flush=True)
time.sleep(60)
'''


def _policies(pid):
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        comm = Path(f'/proc/{pid}/task/{tid}/comm').read_text().strip()
        out[int(tid)] = (comm, os.sched_getscheduler(int(tid)),
                         os.sched_getparam(int(tid)).sched_priority)
    return out


def test_apply_sets_fifo_on_the_python_threads_not_on_the_others():
    if prio.probe_permission().max_fifo < 1:
        pytest.skip('no real-time priority permitted here (the decision is tested above)')
    for which, n, fifo_comms in (('python', 2, {'python'}),
                                 ('data', 3, {'python', 'dds.shm.7411'})):
        child = subprocess.Popen([sys.executable, '-c', _CHILD], stdout=subprocess.PIPE,
                                 text=True)
        try:
            assert child.stdout.readline().strip() == 'up'
            line = prio.apply(Setting('x', fifo=3, threads=which), child.pid)
            assert line.startswith(f'x SCHED_FIFO 3 on {n} of 4 threads'), line
            pol = _policies(child.pid)
            main_comm = pol[child.pid][0]
            got = sorted('python' if c == main_comm else c
                         for c, policy, _ in pol.values() if policy == os.SCHED_FIFO)
            assert set(got) == fifo_comms and len(got) == n, (which, pol)
            assert all(p[1] == os.SCHED_OTHER for p in pol.values() if p[0] == 'dds.udp.7400')
            assert all(p[2] == 3 for p in pol.values() if p[1] == os.SCHED_FIFO)
        finally:
            child.kill()
            child.wait()


def test_apply_nice_reaches_every_thread():
    child = subprocess.Popen([sys.executable, '-c', _CHILD], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'up'
        prio.apply(Setting('r', nice=5), child.pid)
        tids = [int(t) for t in os.listdir(f'/proc/{child.pid}/task')]
        assert len(tids) == 4
        assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {5}
    finally:
        child.kill()
        child.wait()


class _View:
    def publishers(self, topic):
        return []

    def subscriptions(self, topic):
        return [RECORDER_NODE, '/ctl']


def _runner_graph():
    sleep = (sys.executable, '-c', 'import signal, sys, time\n'
             'signal.signal(signal.SIGINT, lambda *_: sys.exit(0))\ntime.sleep(60)')
    procs = (ProcessSpec('recorder', sleep, RECORDER_NODE, 1, nice=5),
             ProcessSpec('ctl', sleep, '/ctl', 0, rt_rank=1),
             ProcessSpec('car', (sys.executable, '-c', 'import time\ntime.sleep(1.0)'), '/car',
                         0, driver=True, rt_rank=2))
    return Graph('test', procs, {}, RECORDER_NODE, ('/clock',), armed_on={'/ctl': '/clock'})


def test_runner_warns_once_and_runs_on_when_not_permitted(tmp_path):
    runner = Runner(_runner_graph(), tmp_path / 'logs', dict(os.environ), _View(), 42,
                    err=open(tmp_path / 'err.txt', 'w'), check_period_s=0.05, poll_s=0.01,
                    priority='fifo', permission=Permission(0, 'RLIMIT_RTPRIO 0'))
    assert runner.run() is None
    err = (tmp_path / 'err.txt').read_text()
    assert err.count('real-time priority not permitted (RLIMIT_RTPRIO 0)') == 1
    # the order: the run is on, then the decision; the nice still applies
    assert err.index('the run is on') < err.index('not permitted') < err.index('recorder nice 5')
    assert 'SCHED_FIFO' not in err
    assert 'CPU s at stop: ' in err


def test_runner_sets_nothing_with_priority_none(tmp_path):
    runner = Runner(_runner_graph(), tmp_path / 'logs', dict(os.environ), _View(), 42,
                    err=open(tmp_path / 'err.txt', 'w'), check_period_s=0.05, poll_s=0.01,
                    priority='none', permission=FULL)
    assert runner.run() is None
    err = (tmp_path / 'err.txt').read_text()
    assert 'priority' not in err


def test_parse_proc_stat_with_a_command_name_with_spaces_and_parentheses():
    from rgiwm_launch.runner import parse_proc_stat_cpu_s
    fields = ['S'] + ['0'] * 10 + ['250', '50'] + ['0'] * 30
    stat = '1234 (a (b) c) ' + ' '.join(fields)
    assert parse_proc_stat_cpu_s(stat, 100.0) == pytest.approx(3.0)
