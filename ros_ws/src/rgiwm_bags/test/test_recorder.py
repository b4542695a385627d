"""The recorder node as a real process: nothing lost, clean close on SIGINT/SIGTERM, SIGKILL
recovery.

Runs inside scripts/test.sh's private network namespace (rosproc.require_confined checks it).
"""

import random
import re
import signal
import subprocess
import sys
import time

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from rgiwm_common.contract import samples_of
from rgiwm_bags.bagindex import bag_is_readable
from rosproc import require_confined, start_publisher, start_recorder


@pytest.fixture(autouse=True)
def _confined():
    require_confined()


def _read(bag, topic):
    """[(k, msg)] of a topic; k from the stamp (ms), as publisher_helper.py writes it; the
    samples of a batched topic (ground truth, controller state) one by one."""
    out = []
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for c, _, raw in r.messages(connections=conns):
            for m in samples_of(r.deserialize(raw, c.msgtype)):
                st = m.clock if c.msgtype == 'rosgraph_msgs/msg/Clock' else m.header.stamp
                out.append(((st.sec * 1_000_000_000 + st.nanosec) // 1_000_000, m))
    return out


def test_burst_is_recorded_completely_and_closes_on_sigint(tmp_path):
    """5,000 messages on each of two topics at full speed, plus a latched reference, all in the
    bag."""
    latched = start_publisher('--spec', '/rear_left/torque_reference:trajectory:latched',
                              '--count', 0, '--hold', 60)
    rec = pub = None
    try:
        latched.wait_line('publisher: start')  # published before the recorder exists
        bag = tmp_path / 'bag'
        rec = start_recorder('-o', bag, '--scenario', 'burst', '--method', 'proposed')
        rec.wait_line('recorder: ready')
        # A history as deep as the burst: the publisher never drops a sample the recorder has
        # not taken yet, however the two processes are scheduled (the recorder must then take
        # every one; a shallower keep-last history would lose samples to a busy machine).
        pub = start_publisher('--spec', '/rear_left/encoders:joint_state',
                              '/rear_left/ground_truth:ground_truth', '--count', 5000,
                              '--depth', 5000)
        done = pub.wait_line('publisher: done', 60)
        assert done.endswith('acked True'), done
        assert pub.stop() == 0
        assert rec.stop(signal.SIGINT) == 0
    finally:
        for p in (pub, rec, latched):
            if p:
                p.ensure_dead()
    assert any(line.startswith('recorder: closed') for line in rec.lines)

    enc = _read(bag, '/rear_left/encoders')
    gt = _read(bag, '/rear_left/ground_truth')
    ref = _read(bag, '/rear_left/torque_reference')
    assert [k for k, _ in enc] == list(range(5000))
    assert [k for k, _ in gt] == list(range(5000))
    assert all(list(m.position) == [float(k), -0.5 * k] for k, m in enc)
    assert all(m.motor_angle_rad == k and m.joint_torque_nm == 0.25 * k and m.contact == k % 3
               for k, m in gt)
    assert len(ref) == 1 and [p.effort[0] for p in ref[0][1].points] == [0.0, 64.0]

    run = yaml.safe_load((bag / 'run.yaml').read_text())
    assert run['closed_cleanly'] is True and run['stop_wall_time']
    assert run['scenario'] == 'burst' and run['method'] == 'proposed'
    assert re.fullmatch('[0-9a-f]{40}', run['git']['commit'] or '')
    assert run['topics']['/rear_left/encoders']['received'] == 5000
    assert run['topics']['/rear_left/encoders']['written'] == 5000
    assert (bag / 'metadata.yaml').is_file()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 10001 and meta['storage_identifier'] == 'mcap'
    with open(bag / 'bag.mcap', 'rb') as f:
        assert make_reader(f).get_summary().statistics.message_count == 10001


def test_sigterm_closes_the_bag(tmp_path):
    bag = tmp_path / 'bag'
    rec = start_recorder('-o', bag, '--topics', '/rear_right/encoders')
    pub = None
    try:
        rec.wait_line('recorder: ready')
        pub = start_publisher('--spec', '/rear_right/encoders:joint_state', '--count', 500,
                              '--rate', 1000)
        pub.wait_line('publisher: done', 30)
        assert rec.stop(signal.SIGTERM) == 0
    finally:
        for p in (pub, rec):
            if p:
                p.ensure_dead()
    assert bag_is_readable(bag)
    assert [k for k, _ in _read(bag, '/rear_right/encoders')] == list(range(500))


def test_a_second_signal_skips_the_drain_and_still_closes_the_bag(tmp_path):
    """While messages keep coming the drain would last --drain-timeout (600 s): the first
    SIGINT starts it, the second signal ends it; the bag is closed cleanly, exit code 0."""
    bag = tmp_path / 'bag'
    rec = start_recorder('-o', bag, '--topics', '/rear_left/encoders', '--drain-idle', 60,
                         '--drain-timeout', 600)
    pub = None
    try:
        rec.wait_line('recorder: ready')
        pub = start_publisher('--spec', '/rear_left/encoders:joint_state', '--count', 100000,
                              '--rate', 200)
        pub.wait_line('publisher: start', 30)
        rec.p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 20.0
        while not any('draining and closing the bag' in line for line in rec.err_lines):
            assert time.monotonic() < deadline, '\n'.join(rec.err_lines)
            time.sleep(0.02)
        assert rec.p.poll() is None          # still draining: messages keep coming
        assert rec.stop(signal.SIGTERM) == 0
    finally:
        for p in (pub, rec):
            if p:
                p.ensure_dead()
    assert any(line.startswith('recorder: closed') for line in rec.lines)
    assert bag_is_readable(bag)
    run = yaml.safe_load((bag / 'run.yaml').read_text())
    assert run['closed_cleanly'] is True
    assert run['topics']['/rear_left/encoders']['written'] > 0


def test_sigkill_keeps_a_gap_free_prefix(tmp_path):
    """Killed hard while messages arrive at 1 kHz: after bag_reindex the bag is readable and
    holds a gap-free prefix of what was published. (How much of the tail is lost depends on
    the flush period and the machine's load: printed here, measured in docs/bags.md; a wall-
    clock bound failed at load 11.)"""
    bag = tmp_path / 'bag'
    rec = start_recorder('-o', bag, '--topics', '/rear_left/encoders', '/rear_left/ground_truth')
    pub = None
    try:
        rec.wait_line('recorder: ready')
        pub = start_publisher('--spec', '/rear_left/encoders:joint_state',
                              '/rear_left/ground_truth:ground_truth', '--count', 4000,
                              '--rate', 1000, '--ack-timeout', 0.5)
        pub.wait_line('publisher: start', 30)
        time.sleep(2.0 + random.random())  # any phase of the 0.5 s flush period
        kill_ns = time.time_ns()
        assert rec.stop(signal.SIGKILL) == -signal.SIGKILL
        pub.wait_line('publisher: done', 30)
    finally:
        for p in (pub, rec):
            if p:
                p.ensure_dead()
    assert not bag_is_readable(bag)  # no metadata.yaml, no MCAP summary
    res = subprocess.run([sys.executable, '-m', 'rgiwm_bags.bagindex', str(bag)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert 'rebuilt' in res.stdout
    assert bag_is_readable(bag)
    for topic in ('/rear_left/encoders', '/rear_left/ground_truth'):
        got = _read(bag, topic)
        ks = [k for k, _ in got]
        assert ks == list(range(len(ks))), 'a gap inside the recovered part'
        last_pub_ns = int(got[-1][1].header.frame_id)  # wall time of its publication
        lost_s = (kill_ns - last_pub_ns) / 1e9
        print(f'{topic}: {len(ks)} messages recovered, the last {lost_s:.3f} s before the kill '
              'lost')
        assert ks, f'{topic}: nothing recovered'
        assert last_pub_ns <= kill_ns   # only what was published before the kill
    assert yaml.safe_load((bag / 'run.yaml').read_text())['recovered']['by'] == 'bag_reindex'
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        assert make_reader(f).get_summary() is not None


@pytest.mark.parametrize('executor', ['batch', 'events'])
def test_keeps_up_with_the_main_job_rates(tmp_path, executor):
    """9 topics at 1 kHz and /clock at 100 Hz for 3 s: no message lost (the batch loop and
    the per-message EventsExecutor loop; the printed CPU per message compares them)."""
    bag = tmp_path / 'bag'
    rec = start_recorder('-o', bag, '--executor', executor)
    pubs = []
    streams = [f'/{w}/{leaf}' for w in ('rear_left', 'rear_right')
               for leaf in ('encoders:joint_state', 'motor_torque_command:joint_state',
                            'ground_truth:ground_truth', 'controller_state:controller_state')]
    streams.append('/vehicle/velocity:twist')
    try:
        rec.wait_line('recorder: ready')
        # A history as deep as the run: on a loaded machine the recorder may fall behind by
        # more than the graph's 1 s (docs/bags.md); here it must take every message that
        # reaches it. (The graph's own defence is the launcher's count check.)
        pubs.append(start_publisher('--spec', *streams, '--count', 3000, '--rate', 1000,
                                    '--depth', 3000))
        pubs.append(start_publisher('--spec', '/clock:clock', '--count', 300, '--rate', 100))
        for p in pubs:
            p.wait_line('publisher: start', 30)
        for p in pubs:
            p.wait_line('publisher: done', 60)
            assert p.stop() == 0
        assert rec.stop() == 0
    finally:
        for p in [*pubs, rec]:
            p.ensure_dead()
    run = yaml.safe_load((bag / 'run.yaml').read_text())
    for s in streams:
        assert run['topics'][s.split(':')[0]]['written'] == 3000, s
    assert run['topics']['/clock']['written'] == 300
    # what it cost: 'closed ...: N messages in T s (C s CPU, U us/message)'
    (stats,) = [line for line in rec.err_lines if 'us/message' in line]
    print(stats)


def test_batches_keep_every_message_in_order_per_topic(tmp_path):
    """A long batch period (0.2 s): many messages of two topics queue up between two takes;
    every one is in the bag, each topic in publication order, the log times never go back in
    file order, and the recorder took far fewer batches than messages (so it did batch)."""
    bag = tmp_path / 'bag'
    rec = start_recorder('-o', bag, '--executor', 'batch', '--batch-period', 0.2)
    pub = None
    n = 2000
    try:
        rec.wait_line('recorder: ready')
        pub = start_publisher('--spec', '/rear_left/encoders:joint_state',
                              '/rear_right/encoders:joint_state', '--count', n, '--rate', 2000,
                              '--depth', n)
        assert pub.wait_line('publisher: done', 60).endswith('acked True')
        assert pub.stop() == 0
        assert rec.stop(signal.SIGINT) == 0
    finally:
        for p in (pub, rec):
            if p is not None:
                p.ensure_dead()
    for topic in ('/rear_left/encoders', '/rear_right/encoders'):
        ks = [k for k, _ in _read(bag, topic)]
        assert ks == list(range(n)), topic
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert len(times) == 2 * n
    assert all(a <= b for a, b in zip(times, times[1:]))
    (stats,) = [line for line in rec.err_lines if 'us/message' in line]
    takes = int(re.search(r'batch (\d+) takes', stats)[1])
    assert 0 < takes < n, stats
    run = yaml.safe_load((bag / 'run.yaml').read_text())
    assert run['recorder']['executor'] == 'batch'
    assert run['recorder']['batch_period_s'] == 0.2
