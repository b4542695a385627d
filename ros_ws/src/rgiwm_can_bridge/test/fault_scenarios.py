"""Faults end to end through the lab path (fake car + CAN bridge + a controller, as processes,
over python-can udp_multicast), shared by test_faults_process.py and scripts/bench_faults.py.

Not a test module (no pytest): each ``scenario_*`` function starts the lab, waits for a
stream of torque frames on both wheels, injects one fault, measures per wheel the time from
the fault to zero torque **on the bus** (the receive timestamps of this process's own socket on
the bus, CLOCK_REALTIME like the kernel stamps every frame), checks the order of events and the
bridge's counters, and returns a ``Result``. A broken rule raises ``AssertionError``.

The fault's moment, per scenario (the same clock as the bus timestamps):

- ``controller_kill``: the wall-clock time just before SIGKILL; zero = the bridge's first
  zero-torque frame (its command watchdog, ``TIMEOUT``);
- ``bridge_kill``: the bridge's last frame on the bus (after it nothing of the bridge's comes);
  zero = the first inverter status frame reporting FAULT at 0 N m (the inverter's own watchdog:
  the bridge is dead, nobody else can stop the torque);
- ``corrupt``, ``replay``, ``silence``: the last good encoder frame of the wheel before the
  fault (from then on the bridge gets no fresh sample); zero = the bridge's first zero-torque
  frame (``NO_ENCODER``);
- ``estop``: the time the ``estop`` tool published ``/emergency_stop`` (its ``t_ns``, just
  before ``publish``); zero = the bridge's first zero-torque frame.

Run only inside a private network namespace with nothing but loopback (scripts/test.sh).
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

from rgiwm_can_bridge.codec import (FrameCodec, FrameKind, InverterFault, InverterState,
                                    InverterStatusFrame, Side, TorqueCommandFrame)
from rgiwm_can_bridge.errors import CodecError

HERE = Path(__file__).resolve().parent
GROUP = '239.74.163.2'
WHEELS = ('rear_left', 'rear_right')
TORQUE_NM = 5.0
FAULTS = ('controller_kill', 'bridge_kill', 'corrupt', 'replay', 'silence', 'estop')


@dataclasses.dataclass(frozen=True)
class LabParams:
    """The lab's timing (defaults: those of test_bridge_process.py, which hold on this loaded
    2-core machine at 500 Hz)."""

    period_s: float = 0.002
    command_timeout_s: float = 0.1
    command_max_age_s: float = 0.1
    encoder_timeout_s: float = 0.05
    answer_window_n: int = 200
    recovery_n: int = 10
    fault_frame_period_s: float = 0.01
    inverter_timeout_s: float = 0.05
    plant: str = 'standin_plant:make_plant'


@dataclasses.dataclass
class WheelResult:
    onset_s: float            #: the fault's moment (bus clock, s)
    zero_s: float             #: first zero torque on the bus after it (bus clock, s)
    enabled_after_onset_n: int  #: enabled frames between the fault and the detection

    @property
    def delay_ms(self) -> float:
        return (self.zero_s - self.onset_s) * 1e3


@dataclasses.dataclass
class Result:
    fault: str
    wheels: dict[str, WheelResult]
    notes: dict = dataclasses.field(default_factory=dict)


# -- the test's ear on the bus -------------------------------------------------------------
class Ear:
    """Every frame on the bus with its receive timestamp (s, CLOCK_REALTIME), raw."""

    def __init__(self) -> None:
        self.bus = can.Bus(interface='udp_multicast', channel=GROUP)
        self.msgs: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.msgs.append(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


class Frames:
    """The ear's frames decoded: torque, status and encoder frames, with CRC/counter verdicts."""

    def __init__(self, codec: FrameCodec, msgs: list[can.Message]) -> None:
        self.codec = codec
        torque_ids = {codec.arbitration_id(FrameKind.TORQUE_COMMAND, w): w for w in WHEELS}
        status_ids = {codec.arbitration_id(FrameKind.INVERTER_STATUS, w): w for w in WHEELS}
        enc_ids = {codec.arbitration_id(FrameKind.ENCODER, w, s): w for w in WHEELS
                   for s in Side}
        self.torque = {w: [] for w in WHEELS}     # (ts, TorqueCommandFrame)
        self.status = {w: [] for w in WHEELS}     # (ts, InverterStatusFrame)
        self.encoder = {w: [] for w in WHEELS}    # (ts, good: bool, why)
        self.undecodable = 0                      # torque/status frames that fail the codec
        last_counter: dict[int, int] = {}
        for msg in list(msgs):
            aid, ts = msg.arbitration_id, msg.timestamp
            if aid in enc_ids:
                try:
                    frame = codec.decode(msg)
                except CodecError as err:
                    self.encoder[enc_ids[aid]].append((ts, False, type(err).__name__))
                    continue
                prev = last_counter.get(aid)
                last_counter[aid] = frame.alive_counter
                if prev is not None and frame.alive_counter == prev:
                    self.encoder[enc_ids[aid]].append((ts, False, 'repeated'))
                else:
                    self.encoder[enc_ids[aid]].append((ts, True, ''))
                continue
            wheel = torque_ids.get(aid) or status_ids.get(aid)
            if wheel is None:
                continue
            try:
                frame = codec.decode(msg)
            except CodecError:
                self.undecodable += 1
                continue
            if isinstance(frame, TorqueCommandFrame):
                self.torque[wheel].append((ts, frame))
            elif isinstance(frame, InverterStatusFrame):
                self.status[wheel].append((ts, frame))


def is_zero(frame: TorqueCommandFrame) -> bool:
    return not frame.enable and frame.torque_nm == 0.0


# -- processes ------------------------------------------------------------------------------
class Lines:
    """A process's stdout lines (JSON where possible), read on a thread."""

    def __init__(self, stream) -> None:
        self.q: queue.Queue = queue.Queue()
        self.all: list = []
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            try:
                item = json.loads(line)
            except ValueError:
                item = {'raw': line.rstrip()}
            self.all.append(item)
            self.q.put(item)

    def wait(self, pred, timeout_s: float, what: str):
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


class Lab:
    """Fake car + bridge + controller (+ a diagnostics listener) as processes; a context
    manager that ends whatever it started (SIGCONT, SIGINT, wait; SIGKILL if stuck)."""

    def __init__(self, workdir: Path, params: LabParams = LabParams(),
                 inject: str | None = None) -> None:
        self.dir = Path(workdir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.p = params
        self.inject = inject
        self.codec = FrameCodec()
        self.procs: list[subprocess.Popen] = []
        self.ear: Ear | None = None

    # files and processes
    def _write_params(self) -> tuple[Path, Path]:
        p = self.p
        bridge = self.dir / 'can_bridge.yaml'
        bridge.write_text(f"""can_bridge:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    fault_frame_period_s: {p.fault_frame_period_s}
    idle_bus_s: 1.0
    safety:
      command_timeout_s: {p.command_timeout_s}
      command_max_age_s: {p.command_max_age_s}
      encoder_timeout_s: {p.encoder_timeout_s}
      answer_window_n: {p.answer_window_n}
      recovery_good_commands_n: {p.recovery_n}
""")
        car = self.dir / 'fake_car.yaml'
        car.write_text(f"""fake_car:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{GROUP}', bitrate: 0}}
    period_s: {p.period_s}
    inverter_timeout_s: {p.inverter_timeout_s}
    plant_factory: '{p.plant}'
""")
        return bridge, car

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(x for x in (str(HERE), env.get('PYTHONPATH')) if x)
        env['PYTHONUNBUFFERED'] = '1'
        err = open(self.dir / f'{name}.{len(self.procs)}.stderr', 'w')   # noqa: SIM115
        proc = subprocess.Popen([sys.executable] + args, stdout=subprocess.PIPE, stderr=err,
                                text=True, env=env)
        proc.name = name
        proc.err_file = err
        self.procs.append(proc)
        return proc

    def stderr_of(self, proc) -> str:
        proc.err_file.flush()
        return Path(proc.err_file.name).read_text()

    def start_controller(self) -> tuple[subprocess.Popen, Lines]:
        proc = self.start('controller', [str(HERE / 'can_command_publisher.py'),
                                         '--torque-nm', str(TORQUE_NM)])
        return proc, Lines(proc.stdout)

    def estop(self, *args: str, timeout_s: float = 60) -> dict:
        """Run the ``estop`` tool (``--json``); its one result line."""
        proc = self.start('estop', ['-m', 'rgiwm_can_bridge.estop', '--json', '--wait-s', '30',
                                    *args])
        out, _ = proc.communicate(timeout=timeout_s)
        lines = [json.loads(x) for x in out.splitlines() if x.startswith('{')]
        assert proc.returncode == 0 and lines, (proc.returncode, out, self.stderr_of(proc))
        return lines[-1]

    def __enter__(self) -> 'Lab':
        bridge_yaml, car_yaml = self._write_params()
        self.ear = Ear()
        car_args = ['-m', 'rgiwm_can_bridge.fake_car', '--params-file', str(car_yaml)]
        if self.inject:
            car_args += ['--inject', self.inject]
        self.car = self.start('fake_car', car_args)
        self.bridge = self.start('bridge', ['-m', 'rgiwm_can_bridge.node', '--ros-args',
                                            '-p', f'params_file:={bridge_yaml}'])
        self.diag_proc = self.start('diag', [str(HERE / 'diag_listener.py')])
        self.diag = Lines(self.diag_proc.stdout)
        self.ctl, self.ctl_out = self.start_controller()
        return self

    def __exit__(self, *exc) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                try:
                    os.kill(proc.pid, signal.SIGCONT)
                    proc.send_signal(signal.SIGINT)
                    proc.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.communicate()
            proc.err_file.close()
        if self.ear is not None:
            self.ear.close()

    def stop(self, proc, timeout_s: float = 10) -> tuple[int, str]:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=timeout_s)
        return proc.returncode, out

    # observation
    def frames(self) -> Frames:
        return Frames(self.codec, self.ear.msgs)

    def wait_torque(self, since_s: float = 0.0, timeout_s: float = 60, what: str = '') -> None:
        """Until both wheels have an enabled frame with the controller's torque after since_s."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            f = self.frames()
            if all(any(ts >= since_s and fr.enable and abs(fr.torque_nm - TORQUE_NM) < 0.006
                       for ts, fr in f.torque[w]) for w in WHEELS):
                return
            time.sleep(0.1)
        raise AssertionError(f'no torque on both wheels {what} within {timeout_s} s')

    def wait_zero(self, since_s: float, timeout_s: float = 30) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            f = self.frames()
            if all(any(ts >= since_s and is_zero(fr) for ts, fr in f.torque[w])
                   for w in WHEELS):
                return
            time.sleep(0.05)
        raise AssertionError(f'no zero torque on both wheels within {timeout_s} s')

    def healthy_stream(self) -> None:
        """Torque on both wheels, then 0.5 s more of it (a stream, not the first frame)."""
        self.wait_torque(what='at start-up')
        time.sleep(0.5)

    def diagnostics(self, pred, timeout_s: float = 30, what: str = 'diagnostics'):
        return self.diag.wait(lambda e: e.get('event') == 'diagnostics' and pred(e),
                              timeout_s, what)


def statuses(diag: dict) -> dict:
    return {s['name'].split(': ', 1)[1]: s for s in diag['status']}


def counter(diag: dict, status: str, key: str) -> int:
    return int(statuses(diag).get(status, {}).get('values', {}).get(key, 0))


def detection(frames: Frames, wheel: str, onset_s: float, end_s: float = float('inf'),
              ) -> WheelResult:
    """The first zero-torque frame of ``wheel`` at or after ``onset_s``; checks that nothing but
    zero torque follows it until ``end_s`` (the fault cleared)."""
    after = [(ts, f) for ts, f in frames.torque[wheel] if ts >= onset_s]
    zero = next(((ts, f) for ts, f in after if is_zero(f)), None)
    assert zero is not None, f'{wheel}: no zero-torque frame after the fault'
    held = [(ts, f) for ts, f in after if zero[0] <= ts < end_s]
    bad = [(ts, f) for ts, f in held if not is_zero(f)]
    assert not bad, f'{wheel}: non-zero torque after the detection: {bad[:3]}'
    enabled_before = sum(1 for ts, f in after if ts < zero[0] and f.enable)
    return WheelResult(onset_s, zero[0], enabled_before)


# -- the scenarios ----------------------------------------------------------------------------
def scenario_controller_kill(workdir: Path, params: LabParams = LabParams()) -> Result:
    with Lab(workdir, params) as lab:
        lab.healthy_stream()
        base = lab.diagnostics(lambda e: True, what='a report before the fault')
        t_kill = time.time()
        lab.ctl.kill()
        lab.ctl.communicate(timeout=10)
        lab.wait_zero(t_kill)
        time.sleep(1.0)                     # the dead controller: nothing but zero from now on
        diag = lab.diagnostics(lambda e: all(
            counter(e, w, 'command_TIMEOUT') > counter(base, w, 'command_TIMEOUT')
            for w in WHEELS), what='TIMEOUT counted')
        frames = lab.frames()
    wheels = {w: detection(frames, w, t_kill) for w in WHEELS}
    for w in WHEELS:
        last_enabled = max(ts for ts, f in frames.torque[w] if f.enable)
        assert last_enabled < wheels[w].zero_s, w           # causality on the bus
        assert statuses(diag)[w]['values']['fault'] == 'TIMEOUT', statuses(diag)[w]
    return Result('controller_kill', wheels)


def scenario_bridge_kill(workdir: Path, params: LabParams = LabParams()) -> Result:
    with Lab(workdir, params) as lab:
        lab.healthy_stream()
        lab.bridge.kill()
        lab.bridge.communicate(timeout=10)
        t_dead = time.time()
        end = time.monotonic() + 30
        while time.monotonic() < end:       # both inverters report their watchdog's FAULT
            f = lab.frames()
            if all(any(ts > t_dead and s.state is InverterState.FAULT for ts, s in f.status[w])
                   for w in WHEELS):
                break
            time.sleep(0.05)
        time.sleep(0.3)
        frames = lab.frames()
        code, out = lab.stop(lab.car)
        assert code == 0, lab.stderr_of(lab.car)
    stats = json.loads(out.strip().splitlines()[-1])
    wheels = {}
    for w in WHEELS:
        torque = frames.torque[w]
        last_ts, last = torque[-1]                            # the bridge's last word
        assert last.enable and last.torque_nm != 0.0, 'killed while the torque was enabled'
        after = [(ts, s) for ts, s in frames.status[w] if ts > last_ts]
        trip = next(i for i, (_, s) in enumerate(after) if s.state is InverterState.FAULT)
        assert all(s.state is InverterState.FAULT and s.fault is InverterFault.COMMAND_TIMEOUT
                   and s.actual_torque_nm == 0.0 for _, s in after[trip:]), after[trip:][:3]
        # until the trip the inverter keeps applying the last frame (nothing can stop it)
        assert all(abs(s.actual_torque_nm - TORQUE_NM) < 0.006 for _, s in after[:trip]), \
            after[:trip]
        wheels[w] = WheelResult(last_ts, after[trip][0], 0)
        assert stats['inverters'][w]['fault'] == 'COMMAND_TIMEOUT'
    return Result('bridge_kill', wheels)


def _bus_fault(fault: str, workdir: Path, params: LabParams, hold_s: float = 1.0) -> Result:
    reason = {'silence': None, 'corrupt': 'ChecksumError', 'replay': 'RepeatedCounterError'}
    with Lab(workdir, params, inject=fault) as lab:
        lab.healthy_stream()
        base = lab.diagnostics(lambda e: True, what='a report before the fault')
        t_on = time.time()
        os.kill(lab.car.pid, signal.SIGUSR2)            # the fault begins
        lab.wait_zero(t_on)
        time.sleep(hold_s)
        t_off = time.time()
        os.kill(lab.car.pid, signal.SIGUSR2)            # and ends
        lab.wait_torque(since_s=t_off, what='after the fault ended')
        diag = lab.diagnostics(lambda e: all(
            counter(e, w, 'command_NO_ENCODER') > counter(base, w, 'command_NO_ENCODER')
            and counter(e, w, 'command_recoveries') > counter(base, w, 'command_recoveries')
            for w in WHEELS), what='NO_ENCODER and the recovery counted')
        frames = lab.frames()
        code, out = lab.stop(lab.car)
        assert code == 0, lab.stderr_of(lab.car)
    injected = json.loads(out.strip().splitlines()[-1])['injected']
    on_ns, off_ns = injected['on_ns'][0] / 1e9, injected['off_ns'][0] / 1e9
    assert t_on <= on_ns <= off_ns and t_off <= off_ns
    if reason[fault]:
        assert counter(diag, 'bus', reason[fault]) > counter(base, 'bus', reason[fault])
    wheels = {}
    for w in WHEELS:
        enc = frames.encoder[w]
        if fault == 'silence':
            # the last frame before the gap; in the gap nothing of this wheel's encoders
            onset = max(ts for ts, good, _ in enc if ts < off_ns)
            assert not [ts for ts, _, _ in enc if onset < ts < off_ns]
        else:
            first_bad = next(i for i, (ts, good, _) in enumerate(enc) if ts >= t_on and not good)
            onset = max(ts for ts, good, _ in enc[:first_bad] if good)
            assert all(not good for ts, good, _ in enc[first_bad:] if ts < off_ns), \
                'a good encoder frame during the fault'
        wheels[w] = detection(frames, w, onset, off_ns)
        # the fault came before its detection, which came before the fault ended
        assert onset < wheels[w].zero_s < off_ns
        # the torque came back only after the fault ended, after fresh samples
        first_back = next(ts for ts, f in frames.torque[w] if ts > wheels[w].zero_s and f.enable)
        assert first_back > off_ns
    return Result(fault, wheels, {'injected': {k: v for k, v in injected.items()
                                               if k not in ('on_ns', 'off_ns')}})


def scenario_corrupt(workdir: Path, params: LabParams = LabParams()) -> Result:
    return _bus_fault('corrupt', workdir, params)


def scenario_replay(workdir: Path, params: LabParams = LabParams()) -> Result:
    return _bus_fault('replay', workdir, params)


def scenario_silence(workdir: Path, params: LabParams = LabParams()) -> Result:
    return _bus_fault('silence', workdir, params)


def scenario_estop(workdir: Path, params: LabParams = LabParams()) -> Result:
    with Lab(workdir, params) as lab:
        lab.healthy_stream()
        sent = lab.estop()                               # data=true
        t_stop = sent['t_ns'] / 1e9
        lab.wait_zero(t_stop)
        diag = lab.diagnostics(lambda e: counter(e, 'emergency_stop', 'engaged_now') == 1,
                               what='the stop in the diagnostics')
        st = statuses(diag)
        assert counter(diag, 'emergency_stop', 'zero_frames_at_stop') >= 2
        assert all(st[w]['values']['emergency_stop_held'] == '1' for w in WHEELS)
        time.sleep(0.5)
        lab.estop('--send-false')                        # does not release it
        lab.diagnostics(lambda e: counter(e, 'emergency_stop', 'release_messages') >= 1,
                        what='data=false counted')
        time.sleep(0.5)
        reset = lab.estop('--reset')
        assert reset['ok'] and 'reset' in reset['message'], reset
        t_reset = reset['t_ns'] / 1e9
        lab.wait_torque(since_s=t_reset, what='after the reset')
        diag = lab.diagnostics(lambda e: counter(e, 'emergency_stop', 'resets') == 1 and all(
            statuses(e)[w]['values']['fault'] == 'NONE' for w in WHEELS),
            what='the reset in the diagnostics')
        assert counter(diag, 'emergency_stop', 'engaged_now') == 0
        frames = lab.frames()
    wheels = {w: detection(frames, w, t_stop, t_reset) for w in WHEELS}
    # both wheels at once: between the two wheels' first zero frames no enabled frame at all
    a, b = sorted(r.zero_s for r in wheels.values())
    assert not [ts for w in WHEELS for ts, f in frames.torque[w] if a < ts < b and f.enable]
    # data=false changed nothing; after the reset: a fresh stream first (recovery_n - 1 zero
    # answers), then the torque
    for w in WHEELS:
        back = next(ts for ts, f in frames.torque[w] if ts > t_reset and f.enable)
        zeros = [ts for ts, f in frames.torque[w] if t_reset <= ts < back and is_zero(f)]
        assert len(zeros) >= params.recovery_n - 1, (w, len(zeros))
    return Result('estop', wheels)


SCENARIOS = {
    'controller_kill': scenario_controller_kill, 'bridge_kill': scenario_bridge_kill,
    'corrupt': scenario_corrupt, 'replay': scenario_replay, 'silence': scenario_silence,
    'estop': scenario_estop,
}
