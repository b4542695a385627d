"""The bridge as a process, between the fake car (a process) and a tiny controller (a process).

python-can's udp_multicast carries the CAN frames between the processes, so this test runs
only where multicast cannot leave the machine: in a private network namespace that has nothing
but loopback (scripts/test.sh provides it: lo up, multicast on, 224.0.0.0/4 via lo). The test
itself listens on the same bus (no rclpy in the test process).

Checked: encoder messages arrive on the topic (names, 20-bit quantisation); torque frames
carry the controller's torque once the watchdog is satisfied; a controller that stops (SIGSTOP)
ends in zero-torque frames and nothing else until it resumes; after it resumes, its stale
answers are rejected and the torque comes back only after fresh valid commands; NaN answers
give zero torque after at most the answers already in flight; on SIGINT the bridge sends zero
torque as its last frames and exits cleanly; no frame was corrupt on the way. And the dangerous
case of issue 9: no encoder frames, 50 N m stamped with the current time -> never Enable = 1.

Every assertion is about order and counts (the bus's own receive timestamps, the bridge's
counters), never about how many seconds something took: this machine is shared and loaded.
"""

import importlib.util
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from rgiwm_can_bridge.codec import (RAD_PER_COUNT, EncoderFrame, FrameCodec, FrameKind,
                                    InverterFault, InverterState, InverterStatusFrame,
                                    TorqueCommandFrame)
from rgiwm_can_bridge.params import BusParams, bus_kwargs
from rgiwm_can_bridge.safety import FaultReason

MALFORMED_MESSAGE = FaultReason.MALFORMED.value

HERE = Path(__file__).resolve().parent
#: the bridge's test helpers (the stand-in controller on ROS)
BRIDGE_TESTS = HERE.parents[1] / 'rgiwm_can_bridge' / 'test'
GROUP = '239.74.163.2'
TORQUE_NM = 5.0
# 500 Hz and wide margins: three Python processes at 1 kHz saturate this shared 2-core machine
# (measured: fake car 30 %, bridge 48 %, controller 20 % of a core, with others' jobs running),
# and the test is about behaviour, not speed.
PERIOD_S = 0.002
COMMAND_TIMEOUT_S = 0.1          # the largest the bridge accepts
COMMAND_MAX_AGE_S = 0.1
ANSWER_WINDOW_N = 200            # 0.4 s of samples: the age, not the window, decides
RECOVERY_N = 10
FAULT_FRAME_PERIOD_S = 0.01
ENCODER_TIMEOUT_S = 0.05
MAX_LAG_PERIODS_N = 20           # the fake car's catch-up burst at most (its default)
#: answers that can pass after a controller turned bad: each answers a different sample
#: published less than command_max_age_s before; the frames of a published sample were received
#: less than encoder_timeout_s before its publication (older ones are stale, dropped); the fake
#: car sends one sample per period plus at most a catch-up burst of MAX_LAG_PERIODS_N
IN_FLIGHT_N = round((COMMAND_MAX_AGE_S + ENCODER_TIMEOUT_S) / PERIOD_S) + MAX_LAG_PERIODS_N + 1
WHEELS = ('rear_left', 'rear_right')

only_loopback = [name for _, name in socket.if_nameindex()] == ['lo']
pytestmark = [
    pytest.mark.skipif(not only_loopback,
                       reason='needs a private network namespace with only loopback '
                              '(run through scripts/test.sh)'),
    pytest.mark.skipif(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST',
                       reason='needs the project environment (source scripts/env.sh)'),
]


class Lines:
    """Reads a process's stdout lines (JSON where possible) on a thread."""

    def __init__(self, proc):
        self.q = queue.Queue()
        self.all = []
        threading.Thread(target=self._read, args=(proc.stdout,), daemon=True).start()

    def _read(self, stream):
        for line in stream:
            try:
                item = json.loads(line)
            except ValueError:
                item = {'raw': line.rstrip()}
            self.all.append(item)
            self.q.put(item)

    def wait(self, pred, timeout_s, what):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                item = self.q.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            if pred(item):
                return item
        raise AssertionError(f'timed out after {timeout_s} s waiting for {what}; '
                             f'last lines {self.all[-3:]}')


class Ear:
    """The test's own ear on the bus: every torque frame with its receive time (wall, s)."""

    def __init__(self, codec, kinds=(FrameKind.TORQUE_COMMAND,)):
        self.codec = codec
        ids = [codec.arbitration_id(k, w) for k in kinds for w in WHEELS]
        self.bus = can.Bus(**bus_kwargs(BusParams('udp_multicast', GROUP, 0)),   # CAN FD
                           can_filters=[{'can_id': i, 'can_mask': 0x7FF} for i in ids])
        self.frames = []
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            try:
                self.frames.append((msg.timestamp, self.codec.decode(msg)))
            except Exception:  # noqa: BLE001 - every failure counts (tests assert errors == 0)
                self.errors += 1

    def wait(self, pred, timeout_s, what, since_s=0.0):
        end = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < end:
            items = self.frames[seen:]
            for ts, f in items:
                if ts >= since_s and pred(f):
                    return ts, f
            seen += len(items)
            time.sleep(0.005)
        raise AssertionError(f'timed out after {timeout_s} s waiting for {what}; '
                             f'last frames {self.frames[-4:]}')

    def after(self, since_s, until_s=float('inf'), wheel=None):
        return [(ts, f) for ts, f in list(self.frames) if since_s <= ts < until_s
                and (wheel is None or f.wheel == wheel)]

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


def write_params(tmp_path, plant_factory):
    bridge = tmp_path / 'can_bridge.yaml'
    bridge.write_text(f"""can_bridge:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    fault_frame_period_s: {FAULT_FRAME_PERIOD_S}
    safety:
      command_timeout_s: {COMMAND_TIMEOUT_S}
      command_max_age_s: {COMMAND_MAX_AGE_S}
      encoder_timeout_s: {ENCODER_TIMEOUT_S}
      answer_window_n: {ANSWER_WINDOW_N}
      recovery_good_commands_n: {RECOVERY_N}
    time_source: {{sample_period_s: {PERIOD_S}, max_offset_s: {8 * PERIOD_S}}}
""")
    car = tmp_path / 'fake_car.yaml'
    car.write_text(f"""fake_car:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    period_s: {PERIOD_S}
    inverter_timeout_s: 0.1
    plant_factory: '{plant_factory}'
""")
    return bridge, car


@pytest.fixture
def procs():
    started = []

    def start(args):
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(p for p in (str(HERE), env.get('PYTHONPATH')) if p)
        env['PYTHONUNBUFFERED'] = '1'
        proc = subprocess.Popen([sys.executable] + args, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
        started.append(proc)
        return proc

    yield start
    for proc in reversed(started):           # whatever still runs: SIGINT, then wait
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


def stop(proc, timeout_s=10):
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, out, err


def only_zero(frames):
    return all(not f.enable and f.torque_nm == 0.0 for _, f in frames)


def wheel_values(diag):
    return {s['name'].split(': ')[1]: s for s in diag['status'] if s['name'].endswith(WHEELS)}


def assert_last_frames_zero(ear, wheels, since_s, n):
    """The bridge's last ``n`` torque frames per wheel (after ``since_s``) are zero torque."""
    time.sleep(0.3)                          # let the ear read what is still in its socket
    for wheel in wheels:
        frames = ear.after(since_s, wheel=wheel)
        assert len(frames) >= n, (wheel, frames)
        assert only_zero(frames[-n:]), frames[-n:]


def assert_encoder_message(ev, wheel):
    """An encoder message as the contract says: the wheel's two joints, two 20-bit quantised
    positions, no velocity nor effort, stamped by the car's clock."""
    assert ev['name'] == [f'{wheel}_motor', f'{wheel}_wheel']
    assert len(ev['position']) == 2 and ev['velocity'] == [] and ev['effort'] == []
    for theta in ev['position']:
        counts = theta / RAD_PER_COUNT
        assert abs(counts - round(counts)) < 1e-6      # 20-bit quantised
    assert abs(ev['stamp_ns'] / 1e9 - time.time()) < 60  # the car's clock


def assert_in_flight_then_zero(ear, wheel, since_s, until_s=float('inf')):
    """Between since_s and until_s, at most IN_FLIGHT_N frames of the wheel with torque (the
    answers already in flight), then zero torque only (and some); returns how many passed."""
    window = ear.after(since_s, until_s, wheel)
    enabled = [ts for ts, f in window if f.enable or f.torque_nm != 0.0]
    assert len(enabled) <= IN_FLIGHT_N, len(enabled)
    held = [(ts, f) for ts, f in window if ts > max(enabled, default=since_s)]
    assert held and only_zero(held)
    return len(enabled)


@pytest.mark.parametrize('plant', [
    pytest.param('rgiwm_lab.fake_car:table3_plant', id='sim_plant',
                 marks=pytest.mark.skipif(importlib.util.find_spec('rgiwm_sim') is None,
                                          reason='rgiwm_sim missing')),
    pytest.param('standin_plant:make_plant', id='kinematic_standin'),
])
def test_bridge_between_fake_car_and_controller(tmp_path, procs, plant):
    codec = FrameCodec()
    bridge_yaml, car_yaml = write_params(tmp_path, plant)
    ear = Ear(codec)
    ctl_args = [str(BRIDGE_TESTS / 'can_command_publisher.py'), '--torque-nm', str(TORQUE_NM)]
    try:
        car = procs(['-m', 'rgiwm_lab.fake_car', '--params-file', str(car_yaml)])
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        ctl = procs(ctl_args)
        ctl_out = Lines(ctl)

        # 1. encoder messages on the topic, as the contract says (the two wheels' first
        #    messages come in either order: wait for both, then look at each)
        ctl_out.wait(lambda e: {x['wheel'] for x in ctl_out.all if x.get('event') == 'encoder'}
                     >= set(WHEELS), 60, 'both wheels\' encoders')
        for wheel in WHEELS:
            assert_encoder_message(next(e for e in ctl_out.all if e.get('event') == 'encoder'
                                        and e['wheel'] == wheel), wheel)

        # 2. the controller's torque reaches the bus once the watchdog is satisfied
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable
                     and abs(f.torque_nm - TORQUE_NM) < 0.006, 30, f'{wheel} torque frames')

        # 3. the controller freezes: zero torque, and nothing but zero torque until it resumes
        os.kill(ctl.pid, signal.SIGSTOP)
        t_stop = time.time()
        first_zero = {}
        for wheel in WHEELS:
            ts, f = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 30,
                             f'{wheel} zero torque after SIGSTOP', since_s=t_stop)
            assert f.torque_nm == 0.0
            first_zero[wheel] = ts
        print('zero torque after the controller froze (s, informative):',
              {w: round(ts - t_stop, 3) for w, ts in first_zero.items()})
        time.sleep(0.5)
        # 4. it resumes: its answers to the encoder messages queued meanwhile are too old (out
        #    of the window, or older than command_max_age_s); torque back after fresh ones
        time.sleep(2 * COMMAND_MAX_AGE_S)
        t_cont = time.time()
        for wheel in WHEELS:
            # the answers already in flight when it froze may still pass, also after a zero
            # frame of a transient fault (a loaded machine); at most IN_FLIGHT_N of them, then
            # only zero torque while it is frozen (how many keep-alive frames that is depends
            # on the load: not asserted here, the idle-bus test checks their rate limit)
            assert_in_flight_then_zero(ear, wheel, t_stop, t_cont)
        os.kill(ctl.pid, signal.SIGCONT)
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable, 60,
                     f'{wheel} torque back after SIGCONT', since_s=t_cont)

        def recovered(e):
            wheels = wheel_values(e) if e.get('event') == 'diagnostics' else {}
            return len(wheels) == 2 and all(
                int(s['values'].get('command_recoveries', 0)) >= 2 for s in wheels.values())

        diag = ctl_out.wait(recovered, 30, 'diagnostics after the recovery')
        for name, s in wheel_values(diag).items():
            v = s['values']
            print(name, {k: x for k, x in v.items() if x != '0'})
            # the freeze: TIMEOUT counts a trip of a healthy wheel; on a loaded machine the
            # wheel may already hold zero torque for late answers when it freezes
            stale = int(v.get('command_LATE', 0)) + int(v.get('command_UNANSWERED', 0))
            assert int(v.get('command_TIMEOUT', 0)) >= 1 or stale >= 1
            assert stale >= 1
            assert int(v['encoder_samples']) > 100

        # 5. the controller goes wrong (NaN): zero torque after at most the answers that were
        #    already in flight, and no Enable = 1 until it is right again
        os.kill(ctl.pid, signal.SIGUSR1)
        t_nan = ctl_out.wait(lambda e: e.get('event') == 'nan' and e['on'], 10,
                             'NaN mode')['t_ns'] / 1e9
        n_nan0 = {}
        for wheel in WHEELS:
            ts, _ = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 30,
                             f'{wheel} zero torque for NaN', since_s=t_nan)
            n_nan0[wheel] = ts
        diag = ctl_out.wait(lambda e: e.get('event') == 'diagnostics' and all(
            int(s['values'].get('command_NON_FINITE', 0)) >= 1
            for s in wheel_values(e).values()), 30, 'NON_FINITE counted')
        for s in wheel_values(diag).values():
            assert s['message'].startswith('zero torque'), s['message']
        os.kill(ctl.pid, signal.SIGUSR1)
        t_ok = ctl_out.wait(lambda e: e.get('event') == 'nan' and not e['on'], 10,
                            'NaN mode off')['t_ns'] / 1e9
        for wheel in WHEELS:
            # the answers in flight may pass (also after a transient fault's zero frame on a
            # loaded machine), at most IN_FLIGHT_N; after the last of them only zero torque
            n = assert_in_flight_then_zero(ear, wheel, t_nan, t_ok)
            print(f'{wheel}: {n} answers in flight passed after NaN began')
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable, 60,
                     f'{wheel} torque back after NaN', since_s=t_ok)

        # 6. the controller is killed: zero torque, and never Enable = 1 again
        t_kill = time.time()
        ctl.send_signal(signal.SIGTERM)
        ctl.communicate(timeout=10)
        dead_zero = {}
        for wheel in WHEELS:
            dead_zero[wheel], _ = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable,
                                           30, f'{wheel} zero torque after SIGTERM',
                                           since_s=t_kill)
        time.sleep(0.5)
        for wheel in WHEELS:
            # answers in flight, then zero for good
            assert_in_flight_then_zero(ear, wheel, t_kill)

        # 7. a new controller brings the torque back; the bridge stops (SIGINT) while torque
        #    is enabled: its last frames are zero torque, and it exits 0
        ctl = procs(ctl_args)
        t_new = time.time()
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable, 60,
                     f'{wheel} torque from a new controller', since_s=t_new)
        code, _, err = stop(bridge)
        assert code == 0, err
        assert 'Traceback' not in err, err
        assert_last_frames_zero(ear, WHEELS, t_new, 3)
        stop(ctl)
        code, out, err = stop(car)
        assert code == 0, err
        stats = json.loads(out.strip().splitlines()[-1])
        print('fake car timing:', json.dumps(stats['timing']), 'rx:', json.dumps(stats['rx']))
        assert stats['steps'] > 500
        rx = stats['rx']
        # nothing corrupt on the way (lost datagrams under load show as counter errors only)
        assert rx['accepted'] > 500
        assert not {'ChecksumError', 'DlcError', 'FrameFormatError', 'UnknownFrameError',
                    'SignalValueError'} & set(rx)
        for wheel in WHEELS:
            assert stats['inverters'][wheel]['commands'] > 500
    finally:
        ear.close()
    assert ear.errors == 0


def test_commands_without_encoder_frames_never_enable(tmp_path, procs):
    """Issue 9, the dangerous case: no encoder frame on the bus at all, a publisher sending
    50 N m on rear_left/motor_torque_command stamped with the current time. Not one frame with
    Enable = 1 or a non-zero torque may appear, the bridge must count every command as
    answering nothing, and its diagnostics must never say the torque is enabled."""
    codec = FrameCodec()
    bridge_yaml, _ = write_params(tmp_path, 'standin_plant:make_plant')
    ear = Ear(codec)
    try:
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        pub = procs([str(BRIDGE_TESTS / 'can_command_publisher.py'), '--torque-nm', '50',
                     '--wheels', 'rear_left', '--free-running-hz', '500'])
        pub_out = Lines(pub)

        def many_commands(e):
            w = wheel_values(e).get('rear_left') if e.get('event') == 'diagnostics' else None
            return w is not None and int(w['values'].get('command_commands', 0)) >= 1000

        diag = pub_out.wait(many_commands, 60, '1000 commands at the bridge')
        diag = pub_out.wait(lambda e: e.get('event') == 'diagnostics', 10, 'one more report')
        code, _, err = stop(bridge, timeout_s=10)   # SIGINT: the last frames are zero
        assert code == 0, err
        time.sleep(0.3)
        stop(pub)
    finally:
        ear.close()
    frames = ear.after(0.0)
    rl = [f for _, f in frames if f.wheel == 'rear_left']
    print(f'{len(frames)} torque frames, rear_left {len(rl)}; diagnostics: '
          f'{ {n: s["message"] for n, s in wheel_values(diag).items()} }')
    assert len(rl) >= 10                              # the bridge did talk to the inverter
    assert only_zero(frames), [f for _, f in frames if f.enable or f.torque_nm][:3]
    assert ear.errors == 0
    statuses = wheel_values(diag)
    v = statuses['rear_left']['values']
    n_cmd = int(v['command_commands'])
    assert n_cmd >= 1000
    assert int(v['command_UNANSWERED']) == n_cmd     # every one answered no sample
    assert int(v.get('command_passed', 0)) == 0 and int(v.get('torque_frames', 0)) == 0
    bus = next(s for s in diag['status'] if s['name'] == 'can_bridge: bus')
    assert bus['message'].startswith('idle')
    for e in pub_out.all:                             # never "torque enabled", in any report
        if e.get('event') == 'diagnostics':
            for s in wheel_values(e).values():
                assert 'torque enabled' not in s['message'], s['message']


def test_garbage_command_bytes_are_malformed_zero_torque(tmp_path, procs):
    """The bridge takes the commands raw: a controller that answers every encoder sample with
    bytes that are no JointState at all (published raw on the typed topic) gets every one
    counted MALFORMED (unreadable), and not one frame with Enable = 1 or a non-zero torque
    reaches the bus; the encoder messages go on (the bridge's receive path is unaffected)."""
    codec = FrameCodec()
    bridge_yaml, car_yaml = write_params(tmp_path, 'standin_plant:make_plant')
    ear = Ear(codec)
    try:
        car = procs(['-m', 'rgiwm_lab.fake_car', '--params-file', str(car_yaml)])
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        pub = procs([str(BRIDGE_TESTS / 'can_command_publisher.py'), '--garbage'])
        pub_out = Lines(pub)

        def many_malformed(e):
            wheels = wheel_values(e) if e.get('event') == 'diagnostics' else {}
            return len(wheels) == 2 and all(
                int(s['values'].get('command_MALFORMED', 0)) >= 200 for s in wheels.values())

        diag = pub_out.wait(many_malformed, 60, '200 MALFORMED commands per wheel')
        code, _, err = stop(bridge)
        assert code == 0, err
        assert 'Traceback' not in err, err
        time.sleep(0.3)
        stop(pub)
        stop(car)
    finally:
        ear.close()
    frames = ear.after(0.0)
    print(f'{len(frames)} torque frames; diagnostics: '
          f'{ {n: s["message"] for n, s in wheel_values(diag).items()} }')
    assert only_zero(frames), [f for _, f in frames if f.enable or f.torque_nm][:3]
    assert ear.errors == 0
    for name, s in wheel_values(diag).items():
        v = s['values']
        n_cmd = int(v['command_commands'])
        assert int(v['encoder_samples']) >= n_cmd
        # every command taken was unreadable, each one MALFORMED, none passed
        assert int(v['command_read_unreadable']) == n_cmd
        assert int(v['command_read_fast']) == int(v['command_read_general']) == 0
        assert int(v['command_MALFORMED']) == n_cmd
        assert int(v.get('command_passed', 0)) == 0 and int(v.get('torque_frames', 0)) == 0
        assert s['message'] == f'zero torque: {MALFORMED_MESSAGE}', (name, s['message'])


def test_bridge_killed_leaves_the_inverter_watchdog(tmp_path, procs):
    """The bridge dies (SIGKILL) while torque is enabled: nobody sends zero torque, the last
    torque frame stays in force until the inverter's own watchdog trips (the fake car's
    inverter_timeout_s); from then on the inverter reports FAULT COMMAND_TIMEOUT, 0 N m."""
    codec = FrameCodec()
    bridge_yaml, car_yaml = write_params(tmp_path, 'standin_plant:make_plant')
    ear = Ear(codec, kinds=(FrameKind.TORQUE_COMMAND, FrameKind.INVERTER_STATUS))
    try:
        car = procs(['-m', 'rgiwm_lab.fake_car', '--params-file', str(car_yaml)])
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        ctl = procs([str(BRIDGE_TESTS / 'can_command_publisher.py'), '--torque-nm', str(TORQUE_NM)])
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: isinstance(f, TorqueCommandFrame) and f.wheel == w
                     and f.enable, 60, f'{wheel} torque frames')
        time.sleep(0.5)                             # a stream of torque frames, not the first
        bridge.kill()
        bridge.communicate(timeout=10)
        stop(ctl)
        t_dead = time.time()
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: isinstance(f, InverterStatusFrame) and f.wheel == w
                     and f.state is InverterState.FAULT, 30, f'{wheel} inverter watchdog',
                     since_s=t_dead)
        time.sleep(0.3)
        code, out, err = stop(car)
    finally:
        ear.close()
    assert code == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    for wheel in WHEELS:
        frames = ear.after(0.0, wheel=wheel)
        torque = [(ts, f) for ts, f in frames if isinstance(f, TorqueCommandFrame)]
        last_ts, last = torque[-1]                  # the bridge's last word
        after = [(ts, f) for ts, f in frames if ts > last_ts]
        assert after and all(isinstance(f, InverterStatusFrame) for _, f in after)
        trip = next(i for i, (_, f) in enumerate(after) if f.state is InverterState.FAULT)
        # before the trip the inverter still applies the last frame (a status sent before
        # the car read that frame may show the one before); after it, zero, latched
        applied = {round(f.torque_nm if f.enable else 0.0, 2) for _, f in torque[-2:]}
        assert all(round(f.actual_torque_nm, 2) in applied for _, f in after[:trip]), \
            (applied, after[:trip])
        assert all(f.state is InverterState.FAULT and f.fault is InverterFault.COMMAND_TIMEOUT
                   and f.actual_torque_nm == 0.0 for _, f in after[trip:])
        print(f'{wheel}: last torque frame {last}; inverter FAULT '
              f'{after[trip][0] - last_ts:.3f} s later (informative)')
        inv = stats['inverters'][wheel]
        assert inv['fault'] == 'COMMAND_TIMEOUT' and inv['torque_nm'] == 0.0
        assert inv['fault_COMMAND_TIMEOUT'] >= 1
    assert ear.errors == 0


def test_bad_parameter_is_one_line_and_exit_2(tmp_path):
    """A 1e9 s watchdog is refused at start-up: one line naming the field and the bound."""
    path = tmp_path / 'bad.yaml'
    path.write_text('can_bridge:\n  ros__parameters:\n    safety: {command_timeout_s: 1.0e+9}\n')
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.node', '--ros-args',
                           '-p', f'params_file:={path}'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert 'safety.command_timeout_s: must be <= 0.1' in lines[0]


def test_idle_bus_does_not_spam_the_log(tmp_path, procs):
    """No car on the bus for 4 s: the bridge says so once, keeps zero torque going out at most
    once per fault_frame_period_s (by the frames' own bus timestamps), and stops on SIGTERM
    like on SIGINT."""
    codec = FrameCodec()
    bridge_yaml, _ = write_params(tmp_path, 'standin_plant:make_plant')
    ear = Ear(codec)
    try:
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        ear.wait(lambda f: not f.enable, 30, 'zero torque keep-alive')
        t0 = time.time()
        time.sleep(4.0)
        bridge.send_signal(signal.SIGTERM)
        _, err = bridge.communicate(timeout=10)
        code = bridge.returncode
        time.sleep(0.3)
    finally:
        ear.close()
    assert code == 0, err
    warnings = [line for line in err.splitlines() if '[WARN]' in line or '[ERROR]' in line]
    frames = ear.after(t0)
    print(f'{len(frames)} zero-torque frames in 4 s; log: {warnings}')
    assert only_zero(frames)
    for wheel in WHEELS:
        ts = sorted(t for t, f in ear.after(t0, wheel=wheel))
        gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
        assert len(gaps) >= 10
        # the keep-alive is rate-limited: no burst (the median gap is one period or more)
        assert gaps[len(gaps) // 2] >= 0.9 * FAULT_FRAME_PERIOD_S, gaps[:5]
    assert 1 <= len(warnings) <= 2, warnings        # "idle bus", once
    assert any('idle bus' in w for w in warnings), warnings


def test_lockstep_sample_held_for_its_readers_is_published_when_they_come(tmp_path, procs):
    # Lockstep: the bridge holds a sample until its encoder publisher has matched
    # time_source.lockstep_encoder_subscribers readers, and the fake car sends nothing more
    # until that sample is answered. The release must not wait for the (virtual) safety
    # clock, which stands still then: sample 0 held that way once dead-locked a lab run.
    codec = FrameCodec()
    bridge_yaml = tmp_path / 'can_bridge.yaml'
    bridge_yaml.write_text(f"""can_bridge:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    time_source: {{mode: lockstep, stamp_epoch: zero, sample_period_s: {PERIOD_S},
                   lockstep_encoder_subscribers: 1}}
""")
    bus = can.Bus(**bus_kwargs(BusParams('udp_multicast', GROUP, 0)))
    try:
        procs(['-m', 'rgiwm_can_bridge.node', '--ros-args', '-p', f'params_file:={bridge_yaml}'])
        diag = Lines(procs([str(HERE / 'diag_listener.py')]))
        sample0 = [codec.encode(EncoderFrame(w, 0, 1000, 0, 2000, 0)) for w in WHEELS]

        def held(item):
            if item.get('event') != 'diagnostics':
                return False
            values = wheel_values(item)
            return all(int(values.get(w, {}).get('values', {}).get('encoder_held', 0)) >= 1
                       for w in WHEELS)
        # Sample 0 (the same frames again until the bridge says it holds them: a repeated
        # alive counter is dropped, it is no new sample) with no encoder reader yet.
        end = time.monotonic() + 60
        while True:
            for msg in sample0:
                bus.send(msg)
            try:
                diag.wait(held, 0.3, 'sample 0 held')
                break
            except AssertionError:
                assert time.monotonic() < end, f'sample 0 never held: {diag.all[-2:]}'
        # the reader comes; nothing more is sent: the held sample must reach it
        ctl = Lines(procs([str(BRIDGE_TESTS / 'can_command_publisher.py'), '--torque-nm', '0']))
        ctl.wait(lambda e: {x['wheel'] for x in ctl.all if x.get('event') == 'encoder'}
                 >= set(WHEELS), 60, 'the held sample 0 of both wheels')
        for wheel in WHEELS:
            ev = next(e for e in ctl.all if e.get('event') == 'encoder' and e['wheel'] == wheel)
            assert ev['stamp_ns'] == 0                       # sample 0, virtual time 0
            assert ev['position'][0] == 1000 * RAD_PER_COUNT
    finally:
        bus.shutdown()
