"""scripts/car.sh as a process (issue 11, section 3): refusals, the ordered stop on Ctrl-C with
zero torque as the last frames on the bus, a recorded and reported run without ground truth.

The car's bus is stood in for by udp_multicast on a group of this test's own, inside the
private network namespace of scripts/test.sh, with a fake car process started by the test.
Assertions are on exit codes, lines, and the order of the frames on the bus (the test's own
listener), never on wall-clock time (the timeouts only keep a hung test from hanging). The
Ctrl-C test places each torque frame in the bridge's own sequence (its alive counters) and
compares it with the frame the bridge names in its log line at the signal: no frame with
Enable = 1 after that one.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import can
from rgiwm_nodetest import ROOT, require_confined

from rgiwm_can_bridge.codec import FrameCodec, FrameKind, TorqueCommandFrame
from rgiwm_can_bridge.params import BusParams, bus_kwargs

HANG_S = 300.0
WHEELS = ('rear_left', 'rear_right')


def _env() -> dict[str, str]:
    return {**os.environ, 'RGIWM_IN_NETNS': '1'}


def _car_sh(*args: str, env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    return subprocess.Popen(['bash', str(ROOT / 'scripts' / 'car.sh'), *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**_env(), **(env or {})}, start_new_session=True, **kw)


def _left_behind(marker: str) -> list[str]:
    """Command lines of processes that still mention ``marker`` (this test's bags dir)."""
    out = subprocess.run(['ps', '-eo', 'pid=,args='], capture_output=True, text=True).stdout
    return [ln for ln in out.splitlines() if marker in ln and 'ps -eo' not in ln]


def test_refuses_a_channel_that_does_not_exist(tmp_path):
    require_confined()
    p = _car_sh('--channel', 'nosuch0', '--bags-dir', str(tmp_path))
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'CAN interface nosuch0 does not exist' in lines[0], err
    assert _left_behind(str(tmp_path)) == []


def test_refuses_a_channel_that_is_not_can_fd_capable(tmp_path):
    """lo exists and is up in the test's namespace, MTU 65536: no CAN FD interface (72)."""
    require_confined()
    p = _car_sh('--channel', 'lo', '--bags-dir', str(tmp_path))
    _, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'CAN interface lo is not CAN FD capable (MTU 65536' in lines[0], \
        err
    assert _left_behind(str(tmp_path)) == []


def test_refuses_udp_multicast_to_a_bad_group(tmp_path):
    require_confined()
    p = _car_sh('--interface', 'udp_multicast', '--channel', '10.0.0.1', '--bags-dir',
                str(tmp_path))
    _, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2 and 'multicast group' in err and len(err.splitlines()) == 1, err


def test_refuses_when_no_encoder_frames_arrive(tmp_path):
    """A bus without a car: the bridge refuses after --encoder-wait, nothing is left running,
    and no controller armed (it never had a hardware side listening to its commands)."""
    require_confined()
    p = _car_sh('--interface', 'udp_multicast', '--channel', '239.74.163.71', '--encoder-wait',
                '1', '--duration', '5', '--bags-dir', str(tmp_path))
    _, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2, err
    refusal = [ln for ln in err.splitlines() if 'refused to run' in ln]
    assert len(refusal) == 1, err
    assert 'no encoder samples from rear_left, rear_right within encoders_before_commands_s ' \
           '= 1 s on udp_multicast:239.74.163.71' in refusal[0]
    assert 'armed' not in err
    assert _left_behind(str(tmp_path)) == []


def _fake_car(tmp_path, channel: str) -> subprocess.Popen:
    """The car on the test bus: the fake car (real time) on udp_multicast group ``channel``."""
    car_yaml = tmp_path / 'fake_car.yaml'
    car_yaml.write_text(f"""fake_car:
  ros__parameters:
    bus: {{interface: udp_multicast, channel: '{channel}', bitrate: 0}}
""")
    return subprocess.Popen([sys.executable, '-m', 'rgiwm_lab.fake_car', '--params-file',
                             str(car_yaml)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _hang_report(bags, stderr: str) -> str:
    """What a hung run was doing: the process tree of its bags dir, the tail of every log."""
    out = subprocess.run(['ps', '-eo', 'pid,ppid,stat,etimes,args', '--forest'],
                         capture_output=True, text=True).stdout
    parts = ['processes:', *[ln for ln in out.splitlines() if str(bags) in ln],
             'car.sh stderr (tail):', *stderr.splitlines()[-20:]]
    for log in sorted(bags.glob('*/logs/*.log')):
        tail = log.read_text(errors='replace').splitlines()[-8:]
        parts += [f'--- {log.name} (tail)', *tail]
    return '\n'.join(parts)


class _Ear:
    """The test's listener on the bus: every torque frame, in the order received."""

    def __init__(self, channel: str) -> None:
        self.codec = FrameCodec()
        ids = [self.codec.arbitration_id(FrameKind.TORQUE_COMMAND, w) for w in WHEELS]
        self.bus = can.Bus(**bus_kwargs(BusParams('udp_multicast', channel, 0)),   # CAN FD
                           can_filters=[{'can_id': i, 'can_mask': 0x7FF} for i in ids])
        # a deep socket buffer, so that the ear loses nothing while it waits for the CPU
        # (python-can keeps its socket private: best effort)
        try:
            self.bus._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        except (AttributeError, OSError):
            pass
        self.frames: list[TorqueCommandFrame] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                frame = self.codec.decode(msg)
                if isinstance(frame, TorqueCommandFrame):
                    self.frames.append(frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()


def _frame_numbers(frames: list[TorqueCommandFrame]) -> list[int]:
    """Each frame's number in the bridge's sequence of one wheel (0, 1, ...), from the alive
    counters (the bridge starts at 0 and advances by one per frame): a frame the ear missed
    is a gap; 16 or more missed in a row cannot be told from fewer (the caller checks the last
    number against the bridge's own count)."""
    if not frames:
        return []
    out = [frames[0].alive_counter]
    for a, b in zip(frames, frames[1:]):
        out.append(out[-1] + ((b.alive_counter - a.alive_counter) % 16 or 16))
    return out


def test_ctrl_c_stops_in_order_with_zero_torque_last_on_the_bus(tmp_path):
    require_confined()
    channel = '239.74.163.72'
    ear = _Ear(channel)
    fake = _fake_car(tmp_path, channel)
    bags = tmp_path / 'bags'
    # Started with SIGINT ignored, as `nohup`, `cmd &` in a script or a CI runner start it:
    # bash cannot trap a signal ignored at its start (scripts/sigint.sh), and this run once
    # went on for its whole --duration after the Ctrl-C.
    p = _car_sh('--interface', 'udp_multicast', '--channel', channel, '--duration', '300',
                '--bags-dir', str(bags),
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True)
    reader.start()
    try:
        end = time.monotonic() + HANG_S
        # Torque with Enable = 1 reached the bus for both wheels, and the launcher has seen
        # every controller armed (it looks every 0.5 s, so either may come first): the run is on.
        while not (all(any(f.wheel == w and f.enable for f in list(ear.frames)) for w in WHEELS)
                   and any('all controllers armed' in ln for ln in lines)):
            assert p.poll() is None, ''.join(lines)
            assert time.monotonic() < end, 'no Enable = 1 frame:\n' + ''.join(lines)
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)          # Ctrl-C
        out: list[str] = []
        out_reader = threading.Thread(target=lambda: out.extend(p.stdout), daemon=True)
        out_reader.start()
        try:
            p.wait(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'car.sh still running {HANG_S:g} s after Ctrl-C:\n'
                                 + _hang_report(bags, ''.join(lines))) from None
        reader.join(timeout=30)
        out_reader.join(timeout=30)
        time.sleep(0.5)                       # anything the bridge might still send arrives
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        fake.send_signal(signal.SIGINT)
        fake.communicate(timeout=30)
        ear.close()
    err = ''.join(lines)
    assert p.returncode == 130, err
    assert 'interrupted: the graph was stopped in order' in err
    # The bridge's own line at its signal: from which of its frames on every frame is zero,
    # and the state of each wheel just before: not the controllers' stop (their last word,
    # STOPPED, or their publishers gone): the launcher stopped the bridge first, while the
    # controllers still commanded (a transient fault of this loaded machine may be in force,
    # NO_ENCODER, LATE ...). Its last line: how many frames it sent in all.
    log = next(bags.glob('*_car/logs/can_bridge.log')).read_text()
    at_signal = re.search(r'SIGINT: zero torque with Enable = 0 on every wheel from here on: '
                          r'(.*)$', log, re.M)
    assert at_signal, log[-3000:]
    marks = {m[0]: (int(m[1]), m[2]) for m in
             re.findall(r'(\w+) from frame #(\d+) \(was: ([^)]*)\)', at_signal[1])}
    totals = {m[0]: int(m[1]) for m in re.findall(r'(\w+) (\d+) torque frames in all', log)}
    assert set(marks) == set(totals) == set(WHEELS), (at_signal[0], totals)
    for w in WHEELS:
        frames = [f for f in ear.frames if f.wheel == w]
        numbers = _frame_numbers(frames)
        assert numbers[-1] + 1 == totals[w], \
            f'{w}: the ear lost 16 frames or more in a row: its frames cannot be placed'
        first_zero, was = marks[w]
        assert was not in ('STOPPED', 'PUBLISHER_GONE'), (w, at_signal[0])
        assert not re.search(rf'{w}: the armed publisher .* left /', log[:at_signal.start()]), \
            log[-3000:]
        # Nothing with Enable = 1 from the bridge's first frame after its signal on; the frame
        # before the signal, as far as the ear heard, carried the controller's torque.
        after = [f for n, f in zip(numbers, frames) if n >= first_zero]
        assert after and all(not f.enable and f.torque_nm == 0.0 for f in after), \
            (w, first_zero, [f for f in after if f.enable][:3])
        assert any(f.enable for n, f in zip(numbers, frames) if n < first_zero)
        # The bridge's shutdown frames (3) are the last; nothing with torque after them.
        last_enabled = max(i for i, f in enumerate(frames) if f.enable)
        tail = frames[last_enabled + 1:]
        assert len(tail) >= 3, (w, frames[-6:])
        assert all(not f.enable and f.torque_nm == 0.0 for f in tail), (w, tail[-6:])
    assert _left_behind(str(bags)) == []
    # Recorded and reported: the car's report without ground truth, the bridge's figures.
    report = next(bags.glob('*_car/report.txt')).read_text()
    assert 'NO GROUND TRUTH' in report and 'estimated gear collisions' in report
    assert 'CAN path, proposed' in report


def test_a_run_that_ends_by_its_duration_exits_0_with_a_report(tmp_path):
    """The car's run has no simulator steps to count: its bag is complete when every message
    received was written (the lockstep one-message-per-step check is not for real time)."""
    require_confined()
    channel = '239.74.163.74'
    fake = _fake_car(tmp_path, channel)
    bags = tmp_path / 'bags'
    try:
        p = _car_sh('--interface', 'udp_multicast', '--channel', channel, '--duration', '1',
                    '--bags-dir', str(bags))
        out, err = p.communicate(timeout=HANG_S)
    finally:
        fake.send_signal(signal.SIGINT)
        fake.communicate(timeout=30)
    assert p.returncode == 0, err
    assert '1 s since every controller armed: the run ends' in err
    report = next(bags.glob('*_car/report.txt')).read_text()
    assert 'NO GROUND TRUTH' in report and 'encoder samples:' in report
    assert _left_behind(str(bags)) == []


def test_dry_run_prints_what_would_start_and_starts_nothing(tmp_path):
    require_confined()
    p = _car_sh('--dry-run', '--bags-dir', str(tmp_path))
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 0, err
    names = [ln.split(' ', 1)[0] for ln in out.splitlines() if ' stop rank ' in ln]
    assert names == ['recorder', 'can_bridge', 'reference', 'controller_rear_left',
                     'controller_rear_right']
    assert 'publishers /rear_left/encoders: /can_bridge' in out
    assert 'a real run would refuse: --channel: CAN interface can0 does not exist' in err
    assert not any(tmp_path.iterdir()) and _left_behind(str(tmp_path)) == []


def test_dry_run_leaves_no_temporary_directory_behind(tmp_path):
    """The dry run's parameter files (can_bridge.yaml) go to a directory of its own (mktemp
    under TMPDIR), which is gone when car.sh ends."""
    require_confined()
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    p = _car_sh('--dry-run', '--bags-dir', str(tmp_path / 'bags'), env={'TMPDIR': str(tmp)})
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 0, err
    assert 'can_bridge [/can_bridge]' in out   # it did write and use the bridge's file
    assert list(tmp.iterdir()) == []


def test_dry_run_with_a_bad_encoder_wait_is_bad_input(tmp_path):
    """--encoder-wait nan: one line naming the range, exit 2, nothing left behind."""
    require_confined()
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    p = _car_sh('--dry-run', '--encoder-wait', 'nan', '--bags-dir', str(tmp_path / 'bags'),
                env={'TMPDIR': str(tmp)})
    out, err = p.communicate(timeout=HANG_S)
    assert p.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and '--encoder-wait: must be a number of seconds with 0 < S <= 60, ' \
        "got 'nan'" in lines[0], err
    assert ' stop rank ' not in out
    assert list(tmp.iterdir()) == [] and not (tmp_path / 'bags').exists()
