"""The bridge as a process, between the fake car (a process) and a tiny controller (a process).

python-can's udp_multicast carries the CAN frames between the processes, so this test runs
only where multicast cannot leave the machine: in a private network namespace that has nothing
but loopback (scripts/test.sh provides it: lo up, multicast on, 224.0.0.0/4 via lo). The test
itself listens on the same bus (no rclpy in the test process).

Checked: encoder messages arrive on the topic (names, 20-bit quantisation); torque frames
carry the controller's torque once the watchdog is satisfied; a controller that stops (SIGSTOP)
ends in zero-torque frames within the command timeout; after it resumes, its stale answers are
rejected and the torque comes back only after fresh valid commands; on SIGINT the bridge sends
zero torque and exits cleanly; no frame was corrupt on the way.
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

from rgiwm_can_bridge.codec import RAD_PER_COUNT, FrameCodec, FrameKind

HERE = Path(__file__).resolve().parent
GROUP = '239.74.163.2'
TORQUE_NM = 5.0
# 500 Hz and wide margins: three Python processes at 1 kHz saturate this shared 2-core machine
# (measured: fake car 30 %, bridge 48 %, controller 20 % of a core, with others' jobs running),
# and the test is about behaviour, not speed.
PERIOD_S = 0.002
COMMAND_TIMEOUT_S = 0.1
COMMAND_MAX_AGE_S = 0.4
RECOVERY_N = 10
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

    def __init__(self, codec):
        self.codec = codec
        ids = [codec.arbitration_id(FrameKind.TORQUE_COMMAND, w) for w in WHEELS]
        self.bus = can.Bus(interface='udp_multicast', channel=GROUP,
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
            except Exception:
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

    def after(self, since_s):
        return [(ts, f) for ts, f in list(self.frames) if ts >= since_s]

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


def write_params(tmp_path, plant_factory):
    bridge = tmp_path / 'can_bridge.yaml'
    bridge.write_text(f"""can_bridge:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    safety:
      command_timeout_s: {COMMAND_TIMEOUT_S}
      command_max_age_s: {COMMAND_MAX_AGE_S}
      encoder_timeout_s: 0.05
      recovery_good_commands_n: {RECOVERY_N}
""")
    car = tmp_path / 'fake_car.yaml'
    car.write_text(f"""fake_car:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    period_s: {PERIOD_S}
    inverter_timeout_s: 0.3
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


@pytest.mark.parametrize('plant', [
    pytest.param('rgiwm_can_bridge.fake_car:table3_plant', id='sim_plant',
                 marks=pytest.mark.skipif(importlib.util.find_spec('rgiwm_sim') is None,
                                          reason='rgiwm_sim missing')),
    pytest.param('standin_plant:make_plant', id='kinematic_standin'),
])
def test_bridge_between_fake_car_and_controller(tmp_path, procs, plant):
    codec = FrameCodec()
    bridge_yaml, car_yaml = write_params(tmp_path, plant)
    ear = Ear(codec)
    try:
        car = procs(['-m', 'rgiwm_can_bridge.fake_car', '--params-file', str(car_yaml)])
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        ctl = procs([str(HERE / 'can_command_publisher.py'), '--torque-nm', str(TORQUE_NM)])
        ctl_out = Lines(ctl)

        # 1. encoder messages on the topic, as the contract says
        for wheel in WHEELS:
            ev = ctl_out.wait(lambda e, w=wheel: e.get('event') == 'encoder'
                              and e['wheel'] == w, 60, f'{wheel}/encoders')
            assert ev['name'] == [f'{wheel}_motor', f'{wheel}_wheel']
            assert len(ev['position']) == 2 and ev['velocity'] == [] and ev['effort'] == []
            for theta in ev['position']:
                counts = theta / RAD_PER_COUNT
                assert abs(counts - round(counts)) < 1e-6      # 20-bit quantised
            assert abs(ev['stamp_ns'] / 1e9 - time.time()) < 60  # the car's clock

        # 2. the controller's torque reaches the bus once the watchdog is satisfied
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable
                     and abs(f.torque_nm - TORQUE_NM) < 0.006, 30, f'{wheel} torque frames')

        # 3. the controller freezes: zero torque within the command timeout
        os.kill(ctl.pid, signal.SIGSTOP)
        t_stop = time.time()
        latencies = {}
        for wheel in WHEELS:
            ts, f = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 5,
                             f'{wheel} zero torque after SIGSTOP', since_s=t_stop)
            assert f.torque_nm == 0.0
            latencies[wheel] = ts - t_stop
        print(f'zero torque {latencies} s after the controller froze')
        # not much after the timeout (margin for this loaded machine); that it was the
        # watchdog is checked in the diagnostics below (command_TIMEOUT)
        assert max(latencies.values()) <= COMMAND_TIMEOUT_S + 0.3
        time.sleep(0.5)
        t_check = t_stop + max(latencies.values()) + 0.001
        held = [f for ts, f in ear.after(t_check)]
        assert all(not f.enable and f.torque_nm == 0.0 for f in held)
        assert len(held) >= 2 * 20               # ~100 Hz keep-alive of zero torque, 2 wheels

        # 4. it resumes: its answers to the encoder messages queued meanwhile are older than
        #    command_max_age_s (rejected as late); the torque comes back after fresh ones
        time.sleep(2 * COMMAND_MAX_AGE_S)
        t_cont = time.time()
        os.kill(ctl.pid, signal.SIGCONT)
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable, 30,
                     f'{wheel} torque back after SIGCONT', since_s=t_cont)

        def recovered(e):
            wheels = [s for s in e.get('status', []) if s['name'].endswith(WHEELS)]
            return e.get('event') == 'diagnostics' and len(wheels) == 2 and all(
                int(s['values'].get('command_recoveries', 0)) >= 2 for s in wheels)

        diag = ctl_out.wait(recovered, 10, 'diagnostics after the recovery')
        for s in diag['status']:
            if s['name'].endswith(WHEELS):
                v = s['values']
                print(s['name'], {k: x for k, x in v.items() if x != '0'})
                assert int(v['command_TIMEOUT']) >= 1     # the freeze
                assert int(v['command_LATE']) >= 1        # its stale answers
                assert int(v['encoder_samples']) > 100

        # 5. the controller goes wrong (NaN): zero torque at once, not after a timeout
        os.kill(ctl.pid, signal.SIGUSR1)
        ctl_out.wait(lambda e: e.get('event') == 'nan' and e['on'], 10, 'NaN mode')
        t_nan = time.time()
        for wheel in WHEELS:
            ts, f = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 5,
                             f'{wheel} zero torque for NaN', since_s=t_nan)
            assert ts - t_nan < COMMAND_TIMEOUT_S          # before a timeout could fire
        os.kill(ctl.pid, signal.SIGUSR1)
        ctl_out.wait(lambda e: e.get('event') == 'nan' and not e['on'], 10, 'NaN mode off')
        t_ok = time.time()
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and f.enable, 30,
                     f'{wheel} torque back after NaN', since_s=t_ok)
        diag = ctl_out.wait(lambda e: e.get('event') == 'diagnostics' and all(
            int(s['values'].get('command_NON_FINITE', 0)) >= 1 for s in e['status']
            if s['name'].endswith(WHEELS)), 10, 'NON_FINITE counted')

        # 6. the controller is killed: zero torque within the command timeout
        t_kill = time.time()
        ctl.send_signal(signal.SIGTERM)
        ctl.communicate(timeout=10)
        for wheel in WHEELS:
            ts, f = ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 5,
                             f'{wheel} zero torque after SIGTERM', since_s=t_kill)
            print(f'{wheel}: zero torque {ts - t_kill:.3f} s after the controller was killed')
            assert ts - t_kill <= COMMAND_TIMEOUT_S + 0.3

        # 7. shutdown: the bridge sends zero torque and exits cleanly
        t_int = time.time()
        code, _, err = stop(bridge)
        assert code == 0, err
        for wheel in WHEELS:
            ear.wait(lambda f, w=wheel: f.wheel == w and not f.enable, 5,
                     f'{wheel} zero torque at bridge shutdown', since_s=t_int)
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


def test_idle_bus_does_not_spam_the_log(tmp_path, procs):
    """No car on the bus for 4 s: the bridge says so once, keeps zero torque going out, and
    publishes diagnostics that say idle."""
    codec = FrameCodec()
    bridge_yaml, _ = write_params(tmp_path, 'standin_plant:make_plant')
    ear = Ear(codec)
    try:
        bridge = procs(['-m', 'rgiwm_can_bridge.node', '--ros-args',
                        '-p', f'params_file:={bridge_yaml}'])
        ear.wait(lambda f: not f.enable, 30, 'zero torque keep-alive')
        t0 = time.time()
        time.sleep(4.0)
        n = len(ear.after(t0))
        code, _, err = stop(bridge)
    finally:
        ear.close()
    assert code == 0, err
    warnings = [line for line in err.splitlines() if '[WARN]' in line or '[ERROR]' in line]
    print(f'{n} zero-torque frames in 4 s; log: {warnings}')
    assert 2 * 4 * 70 <= n <= 2 * 4 * 110          # ~100 Hz per wheel (10 ms + one tick)
    assert 1 <= len(warnings) <= 2, warnings        # "idle bus", once
    assert 'idle bus' in warnings[0]
