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
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

from rgiwm_can_bridge.codec import (FrameCodec, FrameKind, InverterFault, InverterState,
                                    InverterStatusFrame, TorqueCommandFrame)
from rgiwm_can_bridge.errors import CodecError
from rgiwm_can_bridge.params import BusParams, bus_kwargs

HERE = Path(__file__).resolve().parent
#: the bridge's test helpers (the stand-in controller on ROS)
BRIDGE_TESTS = HERE.parents[1] / 'rgiwm_can_bridge' / 'test'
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
    #: the bridge counted this fault's own trip (False: the wheel already held zero torque for
    #: another reason when the fault came, a transient of the loaded machine; the delay then
    #: is not this fault's)
    own_trip: bool = True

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
        self.bus = can.Bus(**bus_kwargs(BusParams('udp_multicast', GROUP, 0)))   # CAN FD
        # a deep socket buffer (~1 s of frames), so that the ear loses nothing while this
        # process waits for the CPU (python-can keeps its socket private: best effort)
        try:
            self.bus._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        except (AttributeError, OSError):
            pass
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

    def __init__(self, codec: FrameCodec, msgs: list[can.Message] = ()) -> None:
        self.codec = codec
        self._torque_ids = {codec.arbitration_id(FrameKind.TORQUE_COMMAND, w): w
                            for w in WHEELS}
        self._status_ids = {codec.arbitration_id(FrameKind.INVERTER_STATUS, w): w
                            for w in WHEELS}
        self._enc_ids = {codec.arbitration_id(FrameKind.ENCODER, w): w for w in WHEELS}
        self.torque = {w: [] for w in WHEELS}     # (ts, TorqueCommandFrame)
        self.status = {w: [] for w in WHEELS}     # (ts, InverterStatusFrame)
        self.encoder = {w: [] for w in WHEELS}    # (ts, good: bool, why)
        self.undecodable = 0                      # torque/status frames that fail the codec
        self._last_counter: dict[int, int] = {}
        self.n_fed = 0
        self.feed(msgs)

    def feed(self, msgs) -> None:
        """Decode more frames (in bus order, after those fed before)."""
        codec = self.codec
        for msg in msgs:
            self.n_fed += 1
            aid, ts = msg.arbitration_id, msg.timestamp
            if aid in self._enc_ids:
                wheel = self._enc_ids[aid]
                try:
                    frame = codec.decode(msg)
                except CodecError as err:
                    self.encoder[wheel].append((ts, False, type(err).__name__))
                    continue
                prev = self._last_counter.get(aid)
                self._last_counter[aid] = frame.alive_counter
                if prev is not None and frame.alive_counter == prev:
                    self.encoder[wheel].append((ts, False, 'repeated'))
                else:
                    self.encoder[wheel].append((ts, True, ''))
                continue
            wheel = self._torque_ids.get(aid) or self._status_ids.get(aid)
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


def _torque_lost(self, since_s: float, until_s: float) -> int:
    """Torque frames the ear missed in [since_s, until_s): gaps in the alive counters (the
    bridge advances them by one per frame of a wheel)."""
    lost = 0
    for w in WHEELS:
        frames = [f for ts, f in self.torque[w] if since_s <= ts < until_s]
        lost += sum((b.alive_counter - a.alive_counter - 1) % 16
                    for a, b in zip(frames, frames[1:]))
    return lost


Frames.torque_lost = _torque_lost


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

    def drain(self) -> None:
        """Forget what has been read so far (the next ``wait`` sees only newer lines)."""
        while True:
            try:
                self.q.get_nowait()
            except queue.Empty:
                return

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
        #: the emergency stop's state directory of this lab's processes (its own: a stop one
        #: test persists never holds another test's bridge)
        self.state_dir = self.dir / 'state'
        self.p = params
        self.inject = inject
        self.codec = FrameCodec()
        self.procs: list[subprocess.Popen] = []
        self.ear: Ear | None = None
        self._frames: Frames | None = None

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
        env['RGIWM_STATE_DIR'] = str(self.state_dir)
        err = open(self.dir / f'{name}.{len(self.procs)}.stderr', 'w')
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
        proc = self.start('controller', [str(BRIDGE_TESTS / 'can_command_publisher.py'),
                                         '--torque-nm', str(TORQUE_NM)])
        return proc, Lines(proc.stdout)

    def estop(self, *args: str, timeout_s: float = 60) -> dict:
        """Run the ``estop`` tool (``--json``); its one result line."""
        proc = self.start('estop', ['-m', 'rgiwm_can_bridge.estop', '--here', '--json',
                                    '--wait-s', '30', *args])
        out, _ = proc.communicate(timeout=timeout_s)
        lines = [json.loads(x) for x in out.splitlines() if x.startswith('{')]
        assert proc.returncode == 0 and lines, (proc.returncode, out, self.stderr_of(proc))
        return lines[-1]

    def __enter__(self) -> Lab:
        bridge_yaml, car_yaml = self._write_params()
        self.ear = Ear()
        car_args = ['-m', 'rgiwm_lab.fake_car', '--params-file', str(car_yaml)]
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
        """Everything the ear has heard so far, decoded (incrementally: cheap to call often)."""
        if self._frames is None:
            self._frames = Frames(self.codec)
        msgs = self.ear.msgs
        self._frames.feed(msgs[self._frames.n_fed:len(msgs)])
        return self._frames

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

    def healthy_stream(self, last_n: int = 20, timeout_s: float = 60) -> None:
        """Torque on both wheels, 0.5 s more of it (a stream, not the first frame), and
        then until the last ``last_n`` frames of each wheel are enabled (healthy right now: the
        fault that follows hits a healthy wheel, not one in a transient fault)."""
        self.wait_torque(what='at start-up')
        time.sleep(0.5)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            f = self.frames()
            if all(len(f.torque[w]) >= last_n and all(fr.enable for _, fr in
                                                      f.torque[w][-last_n:]) for w in WHEELS):
                return
            time.sleep(0.02)
        raise AssertionError(f'both wheels never had {last_n} enabled frames in a row')

    def diagnostics(self, pred, timeout_s: float = 30, what: str = 'diagnostics'):
        """The first diagnostics report published from now on that satisfies ``pred``."""
        self.diag.drain()
        return self.diag.wait(lambda e: e.get('event') == 'diagnostics' and pred(e),
                              timeout_s, what)


def statuses(diag: dict) -> dict:
    return {s['name'].split(': ', 1)[1]: s for s in diag['status']}


def counter(diag: dict, status: str, key: str) -> int:
    return int(statuses(diag).get(status, {}).get('values', {}).get(key, 0))


def in_flight_bound(p: LabParams) -> int:
    """Enabled frames that may still pass after a fault began: answers to different samples
    published less than ``command_max_age_s`` before, whose frames were received less than
    ``encoder_timeout_s`` before their publication, one per period plus the fake car's catch-up
    burst (its default ``max_lag_periods_n``, 20)."""
    return round((p.command_max_age_s + p.encoder_timeout_s) / p.period_s) + 20 + 1


def detection(frames: Frames, wheel: str, onset_s: float, end_s: float, bound_n: int,
              ) -> WheelResult:
    """The detection of a fault on the bus: the first zero-torque frame of ``wheel`` after its
    last enabled frame in [onset_s, end_s). Checked: there is one before the fault ended
    (``end_s``), nothing but zero torque follows it until then, and at most ``bound_n`` enabled
    frames came after the fault began (the answers already in flight)."""
    window = [(ts, f) for ts, f in frames.torque[wheel] if onset_s <= ts < end_s]
    enabled = [ts for ts, f in window if f.enable or f.torque_nm != 0.0]
    last_enabled = max(enabled, default=onset_s)
    zero = next((ts for ts, f in window if ts >= last_enabled and is_zero(f)), None)
    assert zero is not None, f'{wheel}: no zero torque on the bus before the fault ended'
    assert len(enabled) <= bound_n, (f'{wheel}: {len(enabled)} enabled frames after the '
                                     f'fault, more than the {bound_n} in flight')
    return WheelResult(onset_s, zero, len(enabled))


# -- the scenarios ----------------------------------------------------------------------------
def scenario_controller_kill(workdir: Path, params: LabParams = LabParams()) -> Result:
    with Lab(workdir, params) as lab:
        lab.healthy_stream()
        base = lab.diagnostics(lambda e: True, what='a report before the fault')
        lab.healthy_stream()
        t_kill = time.time()
        lab.ctl.kill()
        lab.ctl.communicate(timeout=10)
        lab.wait_zero(t_kill)
        time.sleep(1.0)                     # the dead controller: nothing but zero from now on
        diag = lab.diagnostics(lambda e: all(statuses(e)[w]['values']['fault'] != 'NONE'
                                             for w in WHEELS), what='the wheels faulted')
        frames = lab.frames()
    wheels = {}
    for w in WHEELS:
        wheels[w] = detection(frames, w, t_kill, float('inf'), in_flight_bound(params))
        assert is_zero(frames.torque[w][-1][1])            # the dead controller's last word
        wheels[w].own_trip = counter(diag, w, 'command_TIMEOUT') > \
            counter(base, w, 'command_TIMEOUT')
    return Result('controller_kill', wheels)


def scenario_bridge_kill(workdir: Path, params: LabParams = LabParams()) -> Result:
    with Lab(workdir, params) as lab:
        lab.healthy_stream()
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
        after = [(ts, s) for ts, s in frames.status[w] if ts > last_ts]
        trip = next(i for i, (_, s) in enumerate(after) if s.state is InverterState.FAULT)
        # The inverter's watchdog trips; it names the trip COMMAND_CORRUPT instead when the
        # last thing it got was a frame its codec dropped (a datagram lost on the test bus
        # under load: a counter jump), which its own count shows.
        expected = {InverterFault.COMMAND_TIMEOUT}
        if stats['inverters'][w].get('corrupt', 0):
            expected.add(InverterFault.COMMAND_CORRUPT)
        assert all(s.state is InverterState.FAULT and s.fault in expected
                   and s.actual_torque_nm == 0.0 for _, s in after[trip:]), after[trip:][:3]
        # until the trip the inverter keeps applying the last frame (nothing can stop it; a
        # status sent before the car read that frame may show the one before)
        applied = {round(f.torque_nm if f.enable else 0.0, 2) for _, f in torque[-2:]}
        assert all(round(s.actual_torque_nm, 2) in applied for _, s in after[:trip]), \
            (applied, after[:trip])
        wheels[w] = WheelResult(last_ts, after[trip][0], 0, own_trip=last.enable)
        assert stats['inverters'][w]['fault'] in {f.name for f in expected}
    return Result('bridge_kill', wheels, {'car_rx': stats['rx'], 'car_timing': stats['timing']})


def _bus_fault(fault: str, workdir: Path, params: LabParams, hold_s: float = 1.0) -> Result:
    reason = {'silence': None, 'corrupt': 'ChecksumError', 'replay': 'RepeatedCounterError'}
    with Lab(workdir, params, inject=fault) as lab:
        lab.healthy_stream()
        base = lab.diagnostics(lambda e: True, what='a report before the fault')
        lab.healthy_stream()
        t_on = time.time()
        os.kill(lab.car.pid, signal.SIGUSR2)            # the fault begins
        lab.wait_zero(t_on)
        time.sleep(hold_s)
        t_off = time.time()
        os.kill(lab.car.pid, signal.SIGUSR2)            # and ends
        lab.wait_torque(since_s=t_off, what='after the fault ended')
        diag = lab.diagnostics(lambda e: all(
            counter(e, w, 'command_latches') > counter(base, w, 'command_latches')
            and counter(e, w, 'command_recoveries') > counter(base, w, 'command_recoveries')
            for w in WHEELS), what='the trip and the recovery counted')
        frames = lab.frames()
        code, out = lab.stop(lab.car)
        assert code == 0, lab.stderr_of(lab.car)
    injected = json.loads(out.strip().splitlines()[-1])['injected']
    on_ns, off_ns = injected['on_ns'][0] / 1e9, injected['off_ns'][0] / 1e9
    assert t_on <= on_ns <= off_ns and t_off <= off_ns, (t_on, on_ns, t_off, off_ns)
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
        wheels[w] = detection(frames, w, onset, off_ns, in_flight_bound(params))
        wheels[w].own_trip = counter(diag, w, 'command_NO_ENCODER') > \
            counter(base, w, 'command_NO_ENCODER')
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
    # the stop's own frames: a zero frame of each wheel, one right after the other on the bus
    # (sent together from the callback), after which nothing but zero torque until the reset;
    # whatever zero frame came before them (a transient fault of a loaded machine) is not it
    merged = sorted((ts, w, f) for w in WHEELS for ts, f in frames.torque[w]
                    if t_stop <= ts < t_reset)
    last_enabled = {w: max([ts for ts, ww, f in merged if ww == w and f.enable], default=0.0)
                    for w in WHEELS}
    pair = next(((a, b) for a, b in zip(merged, merged[1:])
                 if a[1] != b[1] and is_zero(a[2]) and is_zero(b[2])
                 and a[0] > last_enabled[a[1]] and b[0] > last_enabled[b[1]]), None)
    lost = frames.torque_lost(t_stop - 0.05, t_reset)
    assert pair is not None or lost, ('no pair of zero frames of both wheels after the stop',
                                      [(ts - t_stop, w, f) for ts, w, f in merged[:12]])
    # both at once: once either wheel shows the stop, the other one never enables again
    assert max(last_enabled.values()) < min(ts for ts, _, _ in pair) if pair else True
    if pair is None:                # the ear lost frames there: per wheel, from its own frames
        wheels = {w: detection(frames, w, t_stop, t_reset, in_flight_bound(params))
                  for w in WHEELS}
    else:
        wheels = {w: WheelResult(t_stop, ts, sum(1 for t, f in frames.torque[w]
                                                 if t_stop <= t < ts and f.enable))
                  for ts, w, _ in pair}
        for w in WHEELS:            # nothing but zero torque after the stop's frames
            assert all(is_zero(f) for t, f in frames.torque[w]
                       if wheels[w].zero_s <= t < t_reset), w
    notes = {'ear_lost_frames': lost} if lost else {}
    # data=false changed nothing; after the reset: a fresh stream first (recovery_n - 1 zero
    # answers), then the torque
    for w in WHEELS:
        back = next(ts for ts, f in frames.torque[w] if ts > t_reset and f.enable)
        zeros = [ts for ts, f in frames.torque[w] if t_reset <= ts < back and is_zero(f)]
        assert len(zeros) >= params.recovery_n - 1, (w, len(zeros))
    return Result('estop', wheels, notes)


SCENARIOS = {
    'controller_kill': scenario_controller_kill, 'bridge_kill': scenario_bridge_kill,
    'corrupt': scenario_corrupt, 'replay': scenario_replay, 'silence': scenario_silence,
    'estop': scenario_estop,
}
