"""The graph launcher (rgiwm_launch) and scripts/sim.sh as processes: a recorder that dies or
runs out of disk ends the run with a non-zero exit naming it; a foreign publisher stops the run
naming the topic; bad arguments and files that disagree stop sim.sh before anything starts.

Inside the private network namespace of scripts/test.sh. Assertions are on exit codes, the
launcher's lines and their order, never on wall-clock time (the timeouts only keep a hung test
from hanging the suite).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
from pathlib import Path

import pytest
import yaml
from rgiwm_nodetest import (CONTROLLER_FILE, HELPERS, PLANT_FILE, ROOT, SCENARIO_FILE,
                            descendants, edited_params, end_pids)
from rgiwm_testproc import env_command

HANG_S = 300.0   # only against a hung test


class Launched:
    """A process whose stderr is read line by line while it runs."""

    def __init__(self, argv, env=None, new_session: bool = False) -> None:
        self.proc = subprocess.Popen(env_command([str(a) for a in argv]), cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, **(env or {})},
                                     start_new_session=new_session)
        self.lines: list[str] = []
        self.out = ''
        self._cond = threading.Condition()
        self._err = threading.Thread(target=self._read, daemon=True)
        self._err.start()
        self._out = threading.Thread(target=self._read_out, daemon=True)
        self._out.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            with self._cond:
                self.lines.append(line.rstrip('\n'))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def _read_out(self) -> None:
        self.out = self.proc.stdout.read()

    def wait_line(self, text: str) -> int:
        """Index of the first stderr line containing ``text``; fails if the process ends first."""
        with self._cond:
            while True:
                for i, line in enumerate(self.lines):
                    if text in line:
                        return i
                if not self._err.is_alive():
                    pytest.fail(f'ended without a line containing {text!r}:\n' + self.stderr)
                if not self._cond.wait(timeout=HANG_S):
                    pytest.fail(f'no line containing {text!r}:\n' + self.stderr)

    def wait(self) -> int:
        """The exit code (after the output is read)."""
        try:
            self.proc.wait(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            self.stop()
            pytest.fail('did not end:\n' + self.stderr)
        self._err.join()
        self._out.join()
        return self.proc.returncode

    def stop(self) -> None:
        """SIGINT if still running, then wait (teardown)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    @property
    def stderr(self) -> str:
        return '\n'.join(self.lines)


def launcher_argv(tmp: Path, *extra, duration='60', method='proposed') -> list:
    return ['rgiwm_launch', 'sim', '--method', method, '--duration', duration,
            '--bag', tmp / 'bag', '--log-dir', tmp / 'logs', *extra]


@pytest.fixture
def launched():
    started: list[Launched] = []

    def start(argv, env=None) -> Launched:
        job = Launched(argv, env)
        started.append(job)
        return job
    try:
        yield start
    finally:
        for job in started:
            job.stop()


def _recorder_pid(launcher_pid: int) -> int:
    pids = [pid for pid, cmd in descendants(launcher_pid).items()
            if b'rgiwm_bags/recorder' in cmd]
    assert len(pids) == 1, descendants(launcher_pid)
    return pids[0]


def test_recorder_killed_mid_run_ends_the_run_naming_it(tmp_path, launched):
    job = launched(launcher_argv(tmp_path))
    armed = job.wait_line('all controllers armed')
    os.kill(_recorder_pid(job.proc.pid), signal.SIGKILL)
    assert job.wait() == 4, job.stderr
    line = (f'rgiwm_launch: recorder ended unexpectedly during the run (killed by SIGKILL); '
            f'the run was stopped; log: {tmp_path / "logs" / "recorder.log"}')
    assert line in job.lines, job.stderr
    assert job.lines.index(line) > armed
    # the simulator was stopped (SIGINT) long before its 60 s: no "done: 60000 steps"
    sim_log = (tmp_path / 'logs' / 'sim.log').read_text()
    assert 'done: 60000 steps' not in sim_log and 'done:' in sim_log
    for wheel in ('rear_left', 'rear_right'):
        assert (tmp_path / 'logs' / f'controller_{wheel}.log').is_file()


@pytest.mark.skipif(os.geteuid() != 0, reason='a tmpfs of our own needs root (unshare -m)')
def test_recorder_out_of_disk_ends_the_run_naming_it(tmp_path, launched):
    full = tmp_path / 'full'
    full.mkdir()
    argv = ['unshare', '-m', 'bash', '-c',
            'mount -t tmpfs -o size=1m tmpfs "$0" && exec "$@"', full,
            *launcher_argv(tmp_path, duration='60')]
    argv[argv.index('--bag') + 1] = full / 'bag'
    job = launched(argv)
    assert job.wait() == 4, job.stderr
    assert (f'rgiwm_launch: recorder ended unexpectedly during the run (exit code 1); the run '
            f'was stopped; log: {tmp_path / "logs" / "recorder.log"}') in job.lines, job.stderr
    assert 'No space left on device' in (tmp_path / 'logs' / 'recorder.log').read_text()
    assert job.wait_line('all controllers armed') < job.wait_line('recorder ended unexpectedly')
    # the recorder's error is one line, echoed once (and once more in the log's tail that
    # follows the failure line); no traceback anywhere
    echoed = [ln for ln in job.lines if 'No space left on device' in ln
              and not ln.startswith('rgiwm_launch:   | ')]
    assert len(echoed) == 1 and 'recorder: error: ' in echoed[0], job.stderr
    assert not [ln for ln in job.lines if 'Traceback' in ln or ln.lstrip(' |').startswith(
        'File "')], job.stderr
    assert 'Traceback' not in (tmp_path / 'logs' / 'recorder.log').read_text()


def _talker(launched, domain_id: int) -> Launched:
    # A publisher that never publishes (first message after 1000 s): only the graph check can
    # see it, not the simulator's rejection of foreign commands.
    return launched(['python', HELPERS / 'msg_talker.py', 'sensor_msgs/msg/JointState',
                     '/rear_left/motor_torque_command', '{}', '--period-s', '1000'],
                    env={'ROS_DOMAIN_ID': str(domain_id)})


def test_foreign_publisher_during_the_run_stops_it(tmp_path, launched):
    job = launched(launcher_argv(tmp_path, '--domain-id', '31'))
    armed = job.wait_line('all controllers armed')
    _talker(launched, 31)
    assert job.wait() == 5, job.stderr
    i = job.wait_line('rgiwm_launch: foreign publisher on /rear_left/motor_torque_command: '
                      'node /msg_talker (expected only /rear_left/rgiwm_controller), ROS domain 31')
    assert i > armed
    assert 'own ROS domain' in job.lines[i]
    # stopped in order: the recorder still closed its bag
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()


def test_foreign_publisher_before_the_run_stops_it(tmp_path, launched):
    talker = _talker(launched, 32)
    job = launched(launcher_argv(tmp_path, '--domain-id', '32'))
    assert job.wait() == 5, job.stderr
    assert any(line.startswith('rgiwm_launch: foreign publisher on '
                               '/rear_left/motor_torque_command: node /msg_talker')
               for line in job.lines), job.stderr
    assert talker.proc.poll() is None


# --- scripts/sim.sh: bad input ----------------------------------------------------------------

def _sim_sh(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', ROOT / 'scripts' / 'sim.sh', *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=HANG_S,
                          env={**os.environ, **(env or {})})


@pytest.mark.parametrize('value', ['-1', 'nan', '0', 'inf', 'ten', '1e9'])
def test_sim_sh_bad_duration_before_setup(value, tmp_path):
    done = _sim_sh('--duration', value, '--bags-dir', tmp_path)
    assert done.returncode == 2
    assert done.stderr == (f"sim.sh: --duration: must be a number of seconds with 0 < duration "
                           f"<= 600, got '{value}'\n")
    assert not any(tmp_path.iterdir())


def test_sim_sh_bogus_method_lists_the_known_ones(tmp_path):
    done = _sim_sh('--methods', 'bogus', '--bags-dir', tmp_path)
    assert done.returncode == 2
    assert done.stderr == ("sim.sh: --methods: unknown method 'bogus' (known: proposed, "
                           "conventional)\n")


def test_sim_sh_unknown_argument():
    done = _sim_sh('--frobnicate')
    assert done.returncode == 2
    assert done.stderr == "sim.sh: unknown argument '--frobnicate' (see --help)\n"


def test_sim_sh_files_that_disagree_start_nothing(tmp_path):
    ctl = edited_params(CONTROLLER_FILE, tmp_path / 'ctl.yaml', 'rgiwm_controller',
                        lambda p: p['controller'].update(control_period_s=0.002))
    bags = tmp_path / 'bags'
    # Already inside test.sh's namespace and set up: RGIWM_IN_NETNS=1 skips both.
    done = _sim_sh('--controller', ctl, '--bags-dir', bags, env={'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 2, done.stderr
    assert (f'rgiwm_launch: {ctl}: controller.control_period_s = 0.002 s differs from '
            f'{PLANT_FILE}: plant.control_period_s = 0.001 s (they must be equal)') \
        in done.stderr.splitlines(), done.stderr
    assert not bags.exists()


def test_sim_sh_out_of_bounds_controller_node_section_starts_nothing(tmp_path):
    # The controller's own node namespace is read by the pre-start check too (it was read
    # only by the controller nodes, after the whole graph had started).
    ctl = edited_params(CONTROLLER_FILE, tmp_path / 'ctl.yaml', 'rgiwm_controller',
                        lambda p: p['node'].update(recorder_batch_steps=1000))
    bags = tmp_path / 'bags'
    done = _sim_sh('--controller', ctl, '--bags-dir', bags, env={'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 2, done.stderr
    assert done.stderr == (f'rgiwm_launch: {ctl}: node.recorder_batch_steps: must be <= 100, '
                           'got 1000\n')
    assert not bags.exists()


def _lab_sh(*args) -> subprocess.CompletedProcess:
    # Already inside test.sh's namespace and set up: RGIWM_IN_NETNS=1 skips both (lab.sh still
    # asks the kernel that lo is alone here).
    return subprocess.run(['bash', ROOT / 'scripts' / 'lab.sh', *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=HANG_S,
                          env={**os.environ, 'RGIWM_IN_NETNS': '1'})


@pytest.mark.parametrize('kind', ['bridge', 'car'])
def test_lab_sh_out_of_bounds_bridge_or_fake_car_file_starts_nothing(tmp_path, kind):
    src = ROOT / 'ros_ws/src'
    if kind == 'bridge':
        bad = edited_params(src / 'rgiwm_can_bridge/config/can_bridge.yaml',
                            tmp_path / 'bridge.yaml', 'can_bridge',
                            lambda p: p['safety'].update(command_timeout_s=5.0))
        field = 'safety.command_timeout_s'
    else:
        bad = edited_params(src / 'rgiwm_lab/config/fake_car.yaml', tmp_path / 'car.yaml',
                            'fake_car', lambda p: p.update(inverter_timeout_s=5.0))
        field = 'inverter_timeout_s'
    bags = tmp_path / 'bags'
    done = _lab_sh(f'--{kind}-params', bad, '--bags-dir', bags)
    assert done.returncode == 2, done.stderr
    assert done.stderr == f'rgiwm_launch: {bad}: {field}: must be <= 0.1, got 5.0\n'
    assert not bags.exists()


def test_sim_sh_a_run_without_a_step_is_refused_before_anything_starts(tmp_path):
    # --duration 1e-9 ran a graph of 0 steps and the report died with a traceback.
    bags = tmp_path / 'bags'
    done = _sim_sh('--duration', '1e-9', '--bags-dir', bags, env={'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 2, done.stderr
    assert done.stderr == (f"rgiwm_launch: --duration: must be >= 0.1 s, 100 control periods "
                           f"({PLANT_FILE}: plant.control_period_s = 0.001 s), the shortest run "
                           "the report has figures for (the impact window, a full recorder "
                           "batch), got '1e-9'\n")
    assert not bags.exists()


def test_sim_sh_a_run_shorter_than_the_rms_window_is_not_judged_and_exits_0(tmp_path):
    # --duration 1: the RMS window [max(2 s, first collision), end] is not reached. The report
    # judged RMS over [2.000, 1.000] and printed [FAIL] four times (sim.sh exited 0 all the
    # same); now those lines say "not judged", nothing FAILs.
    done = _sim_sh('--duration', '1', '--bags-dir', tmp_path / 'bags',
                   env={'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert '[FAIL]' not in out and ', 1.000]' not in out, out
    judged = [ln.strip() for ln in out.splitlines() if ln.strip().startswith('[')]
    not_judged = [ln for ln in judged if ln.startswith('[not judged: shorter than the window]')]
    assert len(not_judged) == 4 and all(' RMS <= ' in ln for ln in not_judged), judged
    assert out.count('not judged: shorter than the window (from ') == 4, out   # summary rows


def test_launcher_misspelled_wheel_is_exit_2_before_any_node(tmp_path):
    def misspell(p):
        p['scenario']['proposed']['rear_rihgt'] = p['scenario']['proposed'].pop('rear_right')
    scen = edited_params(SCENARIO_FILE, tmp_path / 's.yaml', 'rgiwm_reference', misspell)
    done = subprocess.run(env_command(['rgiwm_launch', 'sim', '--method', 'proposed',
                                       '--scenario', str(scen), '--bag', str(tmp_path / 'bag'),
                                       '--log-dir', str(tmp_path / 'logs')]),
                          capture_output=True, text=True, timeout=HANG_S, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.count('\n') == 1, done.stderr
    assert 'scenario.proposed.rear_rihgt: unknown wheel' in done.stderr
    assert not (tmp_path / 'logs').exists()


def test_sim_sh_passes_the_simulators_failure_through(tmp_path, launched):
    # Both methods run at the same time (each on its own domain). A controller of the proposed
    # run stopped (SIGSTOP) mid-run: that lockstep simulator gives up waiting for its command
    # and exits 3; sim.sh stops the conventional run in order (its launcher: interrupted, 130),
    # names the proposed run and exits 3.
    # The conventional run must still be running when the proposed one fails, whatever the
    # machine's speed: its simulator is held (SIGSTOP) from the moment both runs are armed
    # until the proposed run's failure has been reported, so it cannot finish first. Its
    # controllers and recorder wait for samples without a timeout; resumed, the simulator
    # takes the launcher's pending SIGINT and stops in order.
    job = launched(['bash', ROOT / 'scripts' / 'sim.sh', '--duration', '60',
                    '--bags-dir', tmp_path / 'bags'], env={'RGIWM_IN_NETNS': '1'})
    job.wait_line('[proposed] [launch] all controllers armed')
    job.wait_line('[conventional] [launch] all controllers armed')

    def launcher_of(method):
        found = [pid for pid, cmd in descendants(job.proc.pid).items()
                 if b'rgiwm_launch' in cmd and method in cmd.split(b'\0')]
        assert len(found) == 1
        return found[0]

    def child(launcher, name, extra=None):
        found = [pid for pid, cmd in descendants(launcher).items()
                 if name in cmd and (extra is None or extra in cmd)]
        assert len(found) == 1
        return found[0]

    held_sim = child(launcher_of(b'conventional'), b'sim_node')
    stopped_controller = child(launcher_of(b'proposed'), b'controller_node', b'__ns:=/rear_left')

    def resume(pid):
        # its launcher may have killed it already (stopped, it cannot take the SIGINT)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)

    os.kill(held_sim, signal.SIGSTOP)
    try:
        os.kill(stopped_controller, signal.SIGSTOP)
        try:
            job.wait_line('error: lockstep: no motor-torque command from rear_left')
        finally:
            resume(stopped_controller)   # its launcher stops it in order
        failed_at = job.wait_line('rgiwm_launch: sim failed')
    finally:
        resume(held_sim)
    assert job.wait() == 3, job.stderr
    failed = [line for line in job.lines if line.startswith('rgiwm_launch: sim failed')]
    assert len(failed) == 1 and failed[0].startswith('rgiwm_launch: sim failed (exit code 3); '
                                                     'log: ') and failed[0].endswith('sim.log')
    assert '/proposed/' in failed[0] and job.lines.index(failed[0]) == failed_at
    # the conventional run was stopped in order after the failure, not left running
    assert job.wait_line('rgiwm_launch: interrupted') > failed_at
    assert job.lines[-1].startswith('sim.sh: the proposed run failed (exit code 3)')
    assert 'comparison' not in job.out   # no report


def _alive(pid: int, cmd: bytes) -> bool:
    """Whether ``pid`` still runs ``cmd`` (not a zombie, not a reused pid)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        return state != 'Z' and Path(f'/proc/{pid}/cmdline').read_bytes() == cmd
    except (OSError, IndexError):
        return False


def test_ctrl_c_of_sim_sh_stops_every_run_in_order_and_exits_130(tmp_path):
    # SIGINT to sim.sh's whole process group (a Ctrl-C on its terminal) while both methods'
    # graphs run: exit 130 only once every launcher and node it started has ended, each bag
    # closed by its recorder.
    bags = tmp_path / 'bags'
    # a process group of its own, as a script started from a terminal
    job = Launched(['bash', ROOT / 'scripts' / 'sim.sh', '--duration', '60', '--bags-dir', bags],
                   env={'RGIWM_IN_NETNS': '1'}, new_session=True)
    proc = job.proc
    left: dict[int, bytes] = {}
    try:
        job.wait_line('[proposed] [launch] all controllers armed')
        job.wait_line('[conventional] [launch] all controllers armed')
        left = descendants(proc.pid)
        nodes = [cmd for cmd in left.values()
                 if b'sim_node' in cmd or b'rgiwm_bags/recorder' in cmd]
        assert len(nodes) == 4, left     # a simulator and a recorder per method
        os.killpg(proc.pid, signal.SIGINT)
        code = job.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        still = {pid: cmd for pid, cmd in left.items() if _alive(pid, cmd)}
        end_pids(still)
    assert code == 130, job.stderr
    assert not still, (still, job.stderr)
    assert 'unbound variable' not in job.stderr
    assert job.lines[-1].startswith('sim.sh: interrupted: every run was stopped in order'), \
        job.stderr
    for method in ('conventional', 'proposed'):
        bag = next(bags.glob(f'*_{method}'))
        assert yaml.safe_load((bag / 'run.yaml').read_text())['closed_cleanly'] is True, bag
        # its launcher stopped the graph in order, asked by sim.sh ('in': the two launchers
        # share sim.sh's stderr, a line of one can land behind an unfinished line of the other)
        asked = job.wait_line('sim.sh: SIGINT: stopping every run in order')
        assert job.wait_line(f'[{method}] [launch] SIGINT: stopping the graph in order') > asked
    assert job.stderr.count('rgiwm_launch: interrupted: the graph was stopped in order') == 2
    assert 'comparison' not in job.out   # no report
