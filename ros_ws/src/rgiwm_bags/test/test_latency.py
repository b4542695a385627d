"""The latency probe (rgiwm_bags.latency, issue 6 figure 3): its statistics core on synthetic
time stamps, its CDR stamp reader against rclpy's serializer, and the probe as a real process
against the real-time graph (simulator, reference generator, two controllers).

The process test runs inside scripts/test.sh's private network namespace
(rosproc.require_confined checks it). It asserts that the probe measured, not how fast.
"""

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from rgiwm_bags.latency import (CLOCKS, LatencyRecorder, format_report, spread_us,
                                stamp_from_cdr, wheel_latency)
from rosproc import Proc, require_confined

T_NS = 1_000_000
ROOT = Path(__file__).resolve().parents[4]
INSTALL = ROOT / 'ros_ws' / 'install'
WHEELS = ('rear_left', 'rear_right')


def _synthetic(n, latency_ns, t0_ns=5_000_000_000, arrival_dev_ns=None):
    """Encoder stamps k T, arrivals t0 + k T (+ deviations), commands latency_ns later."""
    stamps = np.arange(n, dtype=np.int64) * T_NS
    arrivals = t0_ns + stamps + (0 if arrival_dev_ns is None else np.asarray(arrival_dev_ns))
    return stamps, arrivals, stamps.copy(), arrivals + np.asarray(latency_ns, dtype=np.int64)


# -- the statistics core -------------------------------------------------------------------

def test_constant_latency_gives_that_latency_and_no_miss():
    r = wheel_latency(*_synthetic(1000, 250_000), T_NS)
    assert r.encoders_n == r.answered_n == 1000
    assert (r.latency.p50_us, r.latency.p99_us, r.latency.max_us) == (250.0, 250.0, 250.0)
    assert r.misses_n == 0 and r.miss_rate == 0.0 and r.negative_n == 0
    assert r.encoder_jitter.max_us == 0.0 and r.encoder_gaps_n == 0
    assert (r.window_start_stamp_ns, r.window_end_stamp_ns) == (0, 999 * T_NS)


def test_latency_percentiles_are_numpys_of_the_pairs():
    rng = np.random.default_rng(3)
    lat = rng.integers(50_000, 900_000, 2000)
    r = wheel_latency(*_synthetic(2000, lat), T_NS)
    p50, p99 = np.percentile(lat, [50, 99])
    assert r.latency.p50_us == pytest.approx(p50 / 1e3)
    assert r.latency.p99_us == pytest.approx(p99 / 1e3)
    assert r.latency.max_us == lat.max() / 1e3


def test_late_and_missing_commands_are_misses():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(1000, 300_000)
    cmd_t[[10, 20, 30]] += 800_000               # 1.1 ms: after the period ended
    cmd_t[40] = enc_t[40] + T_NS                 # exactly one period: still on time
    keep = np.ones(1000, dtype=bool)
    keep[[100, 200]] = False                     # never answered
    r = wheel_latency(enc_s, enc_t, cmd_s[keep], cmd_t[keep], T_NS)
    assert r.unanswered_n == 2
    assert r.misses_n == 3 + 2
    assert r.miss_rate == pytest.approx(5 / 1000)
    assert r.answered_n == 998
    assert r.latency.max_us == pytest.approx(1100.0)


def test_window_starts_at_the_first_answer_plus_the_warm_up():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(3000, 200_000)
    # Controllers not listening for the first 50 samples, then slow for a while (start-up).
    cmd_s, cmd_t = cmd_s[50:], cmd_t[50:].copy()
    cmd_t[:400] += 5_000_000
    r0 = wheel_latency(enc_s, enc_t, cmd_s, cmd_t, T_NS)
    assert r0.before_first_answer_n == 50 and r0.warmup_n == 0
    assert r0.encoders_n == 2950 and r0.misses_n == 400 and r0.window_start_stamp_ns == 50 * T_NS
    r1 = wheel_latency(enc_s, enc_t, cmd_s, cmd_t, T_NS, warmup_ns=500 * T_NS)
    assert r1.before_first_answer_n == 50 and r1.warmup_n == 500
    assert r1.encoders_n == 2450 and r1.misses_n == 0 and r1.window_start_stamp_ns == 550 * T_NS
    assert r1.latency.max_us == 200.0


def test_jitter_is_the_deviation_of_consecutive_arrivals_from_the_period():
    dev = np.zeros(1000, dtype=np.int64)
    dev[100] = 300_000      # one arrival 0.3 ms late: |dt - T| = 0.3 ms before and after it
    dev[500] = -50_000
    r = wheel_latency(*_synthetic(1000, 100_000, arrival_dev_ns=dev), T_NS)
    d = np.abs(np.diff(dev))
    assert r.encoder_jitter.max_us == 300.0
    assert r.encoder_jitter.p99_us == pytest.approx(np.percentile(d, 99) / 1e3)
    assert r.encoder_jitter.p50_us == 0.0


def test_lost_encoder_messages_are_gaps_not_jitter_and_their_commands_unpaired():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(1000, 100_000)
    keep = np.ones(1000, dtype=bool)
    keep[[300, 301, 302, 700]] = False           # the probe never got these encoder messages
    r = wheel_latency(enc_s[keep], enc_t[keep], cmd_s, cmd_t, T_NS)
    assert r.encoder_gaps_n == 4 and r.encoder_jitter.max_us == 0.0
    assert r.unpaired_commands_n == 4 and r.encoders_n == 996 and r.misses_n == 0


def test_stamps_off_the_period_grid_still_pair_and_count_as_consecutive():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(1000, 100_000)
    wobble = np.tile([0, 20_000, -15_000, 5_000], 250)   # a bridge's stamps from the car's clock
    r = wheel_latency(enc_s + wobble, enc_t, cmd_s + wobble, cmd_t, T_NS)
    assert r.encoders_n == 1000 and r.encoder_gaps_n == 0 and r.latency.max_us == 100.0


def test_duplicates_count_once_at_their_first_arrival_and_order_does_not_matter():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(500, 100_000)
    rng = np.random.default_rng(1)
    order = rng.permutation(500)
    dup_s = np.concatenate([cmd_s[order], cmd_s[:10]])
    dup_t = np.concatenate([cmd_t[order], cmd_t[:10] + 5_000_000])   # resent much later
    r = wheel_latency(enc_s[::-1], enc_t[::-1], dup_s, dup_t, T_NS)
    assert r.encoders_n == 500 and r.misses_n == 0 and r.latency.max_us == 100.0


def test_a_command_before_its_encoder_message_is_negative():
    enc_s, enc_t, cmd_s, cmd_t = _synthetic(100, 50_000)
    cmd_t[5] = enc_t[5] - 20_000
    r = wheel_latency(enc_s, enc_t, cmd_s, cmd_t, T_NS)
    assert r.negative_n == 1 and r.misses_n == 0


def test_nothing_answered_gives_no_window():
    enc_s, enc_t, _, _ = _synthetic(100, 0)
    r = wheel_latency(enc_s, enc_t, [], [], T_NS)
    assert r.encoders_n == 0 and r.before_first_answer_n == 100
    assert math.isnan(r.miss_rate) and math.isnan(r.latency.p99_us)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match='period_ns'):
        wheel_latency([0], [0], [0], [0], 0)
    with pytest.raises(ValueError, match='stamps'):
        wheel_latency([0, 1], [0], [0], [0], T_NS)
    with pytest.raises(ValueError, match='warmup_ns'):
        wheel_latency([0], [0], [0], [0], T_NS, warmup_ns=-1)
    with pytest.raises(ValueError, match='clock'):
        LatencyRecorder(['w'], T_NS).report('wall')
    assert math.isnan(spread_us(np.empty(0)).p50_us)


def test_recorder_keeps_three_clocks_and_gives_strict_json():
    rec = LatencyRecorder(['w'], T_NS)
    for k in range(10):
        base = 1_000_000_000 + k * T_NS
        # probe clock: 200 us; DDS reception: 150 us; publish: source 50 us before reception
        rec.add_encoder('w', k * T_NS, base, base + 10_000, base - 40_000)
        rec.add_command('w', k * T_NS, base + 200_000, base + 160_000)
    data = rec.to_dict()
    got = {c: data['clocks'][c]['w']['latency']['p50_us'] for c in CLOCKS}
    assert got == {'probe': 200.0, 'dds': 150.0, 'publish': 200.0}
    text = json.dumps(data, allow_nan=False)       # no NaN anywhere, also for empty wheels
    json.dumps(LatencyRecorder(['w'], T_NS).to_dict(), allow_nan=False)
    assert 'probe' in format_report(json.loads(text), 500.0, 0.001)


def test_stamp_from_cdr_reads_the_header_stamp_of_rclpys_serialization():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from builtin_interfaces.msg import Time

    for sec, nanosec in ((0, 0), (12, 345_678_901), (2_000_000_000, 999_999_999)):
        msg = JointState(name=['a_motor', 'a_wheel'], position=[1.0, 2.0])
        msg.header.stamp = Time(sec=sec, nanosec=nanosec)
        assert stamp_from_cdr(serialize_message(msg)) == sec * 1_000_000_000 + nanosec
    with pytest.raises(ValueError, match='little-endian'):
        stamp_from_cdr(b'\x00\x00' + bytes(20))        # big-endian CDR
    with pytest.raises(ValueError):
        stamp_from_cdr(b'\x00\x01\x00')


# -- the probe against the real-time graph -------------------------------------------------

def _exe(package, name):
    path = INSTALL / package / 'lib' / package / name
    if not path.exists():
        pytest.fail(f'{path} is missing: build the workspace (scripts/setup.sh)')
    return str(path)


def _wait_err(proc, text, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if any(text in line for line in list(proc.err_lines)):
            return
        if proc.p.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f'{proc.name}: no "{text}" on stderr within {timeout_s} s (rc={proc.p.poll()}):'
                '\n' + '\n'.join(proc.err_lines[-30:]))


def test_probe_measures_both_wheels_of_the_realtime_graph(tmp_path):
    """Probe, reference generator, two proposed controllers, then the simulator in real-time
    mode for 4 s (discovery may take ~3 s here, so 2 s could end before the probe matched)."""
    require_confined()
    src = ROOT / 'ros_ws' / 'src'
    out = tmp_path / 'latency.json'
    procs = []
    try:
        probe = Proc([_exe('rgiwm_bags', 'latency_probe'), '--json', str(out),
                      '--idle-stop-s', '1.5', '--diagnostics', '/sim/diagnostics'], 'probe')
        procs.append(probe)
        probe.wait_line('latency_probe: ready', 20)
        procs.append(Proc([_exe('rgiwm_control', 'reference_node'), '--ros-args', '-p',
                           f'params_file:={src}/rgiwm_control/config/paper_start.yaml',
                           '-p', 'method:=proposed', '-p', 'use_sim_time:=true'], 'reference'))
        ctrls = [Proc([_exe('rgiwm_control', 'controller_node'), '--ros-args', '-r',
                       f'__ns:=/{w}', '-p',
                       f'params_file:={src}/rgiwm_control/config/controller.yaml',
                       '-p', 'method:=proposed'], f'controller_{w}') for w in WHEELS]
        procs += ctrls
        for c in ctrls:
            _wait_err(c, 'armed', 30)
        sim = Proc([_exe('rgiwm_sim', 'sim_node'), '--ros-args', '-p',
                    f'params_file:={src}/rgiwm_sim/config/plant.yaml', '-p', 'mode:=realtime',
                    '-p', 'duration_s:=4'], 'sim')
        procs.append(sim)
        assert sim.p.wait(30) == 0, '\n'.join(sim.err_lines[-20:])
        assert probe.p.wait(15) == 0, '\n'.join(probe.err_lines[-20:])
    finally:
        for proc in reversed(procs):
            proc.ensure_dead()
    data = json.loads(out.read_text())
    assert data['wheels'] == list(WHEELS) and data['period_ns'] == T_NS
    assert json.loads(probe.lines[-1]) == data          # the same figures on stdout
    for clock in CLOCKS:
        for w in WHEELS:
            r = data['clocks'][clock][w]
            assert r['answered_n'] > 0 and r['encoders_n'] >= r['answered_n'], (clock, w, r)
            # paired by stamp: a fraction of a second at most, not a clock offset; from the
            # encoder's publication the command can only come later (on the probe's receive
            # clocks it may arrive first: the probe is a third party)
            assert -1e6 < r['latency']['p50_us'] < 1e6, (clock, w, r)
            if clock == 'publish':
                assert r['latency']['p50_us'] > 0.0 and r['negative_n'] == 0, (w, r)
            assert r['latency']['max_us'] >= r['latency']['p99_us'] >= r['latency']['p50_us']
            assert r['encoder_jitter']['p50_us'] is not None
            assert 0.0 <= r['miss_rate'] <= 1.0
    loops = [m['status']['rgiwm_sim/loop'] for m in data['diagnostics']
             if 'rgiwm_sim/loop' in m['status']]
    assert loops and all('tick_lateness_p99_us' in v for v in loops)
