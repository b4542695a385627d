#!/usr/bin/env python3
"""What one message operation of the per-step path costs on this machine.

    scripts/bench_msgpath.py [--count 2000] [--period-us 500] [--pingpong 2000] [--quick]
                             [--modes sync,async] [--json FILE] [--no-setup]

Measures in one run, per operation (p50 / p99 in us), on a 2-joint sensor_msgs/JointState (the
encoder message):

1. **codec**, in-process: rclpy's ``serialize_message`` / ``deserialize_message`` of every
   per-step message type against the fixed-layout codec (``rgiwm_common.cdr``: ``pack``,
   ``pack_into``, ``unpack``), and the refill of a reused message object as the nodes do it;
2. **publish**, per publication mode (Fast DDS default = synchronous, and
   ``RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS``, each in its own process): ``publish(msg)``
   of a message object against ``publish(bytes)`` of the codec's bytes and
   ``handle.publish_raw(bytearray)`` of a reused buffer, with 0, 1 and 2 matched subscribers
   in other processes (1: a message-taking one, like a controller; 2: plus a ``raw=True`` one,
   like the recorder), paced at --period-us; plus the publisher process's CPU time per publish
   (all its threads: the asynchronous mode's Fast DDS thread too);
3. **take**, in those subscribers (one rcl wait set, ``take_message`` like
   ``rgiwm_common.noderun.SubscriptionWaiter``): a take as a message object plus reading the
   stamp and positions, against a raw take plus ``cdr`` ``unpack``; the subscriber's CPU time
   per message;
4. **lockstep ping-pong**, back to back: ping publishes an encoder message, pong takes it and
   answers a command with its stamp, ping takes the answer (the one exchange of a lockstep step,
   per wheel), message path against the serialized path, without and with a raw reader on both
   topics (the recorder): round-trip p50 / p99 and exchanges per second.

Then a table of the ratios measured in the same run and the per-step cost they predict for the
node graph in lockstep (docs/performance.md, "The per-step message path").

Inside a private network namespace (lo only, scripts/env.sh: DDS discovery on loopback), entered
by itself like scripts/bench_realtime.py. Sets itself up first (scripts/setup.sh; --no-setup
skips it).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WHEEL = 'rear_left'   # the joint names of the encoder message measured (its real layout)
BENCH_NS = 'bench_msgpath'   # the topics' namespace, apart from a running graph's
VARIANTS = ('message', 'bytes', 'bytearray')   # publish(msg), publish(bytes), publish_raw(buf)
PATHS = ('message', 'serialized')              # the lockstep ping-pong's two paths
MODES = {'sync': None, 'async': 'ASYNCHRONOUS'}


# -- statistics --------------------------------------------------------------------------------

def stats_us(ns: list[int]) -> dict:
    """p50 / p99 / mean in us of durations in ns."""
    if not ns:
        return {'n': 0, 'p50_us': None, 'p99_us': None, 'mean_us': None}
    s = sorted(ns)
    return {'n': len(s), 'p50_us': s[len(s) // 2] / 1e3,
            'p99_us': s[min(len(s) - 1, int(0.99 * len(s)))] / 1e3,
            'mean_us': sum(s) / len(s) / 1e3}


def batch_stats(fn, batches: int = 200, size: int = 50) -> dict:
    """Per-op p50 / p99 of ``fn`` over ``batches`` batches of ``size`` calls (each batch timed
    once: timer overhead out of the figure)."""
    per = []
    clock = time.perf_counter_ns
    for _ in range(batches):
        t0 = clock()
        for _ in range(size):
            fn()
        per.append((clock() - t0) / size)
    return stats_us(per)


# -- the rclpy side (roles run as processes by the bench) --------------------------------------

def _enc_topic() -> str:
    from rgiwm_common.contract import ENCODERS
    return ENCODERS.name_in(BENCH_NS)


def _cmd_topic() -> str:
    from rgiwm_common.contract import MOTOR_TORQUE_COMMAND
    return MOTOR_TORQUE_COMMAND.name_in(BENCH_NS)


def _qos():
    from rgiwm_common.contract import STREAM_QOS
    from rgiwm_common.contract_ros import qos_profile
    return qos_profile(STREAM_QOS)


def _stop_flag() -> dict:
    stop = {'flag': False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.update(flag=True))
    return stop


def _init(name: str):
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return rclpy, rclpy.create_node(name)


def _wait_set(node, subs):
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)

    def wait(timeout_s: float) -> set:
        ws.clear_entities()
        for sub in subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9))
        return ws.get_ready_entities('subscription')
    return wait


def role_sub(take: str, topics: list[str]) -> int:
    """A subscriber on ``topics``: ``take`` = message (take a message object, read stamp and
    positions) or raw (take bytes, ``cdr`` unpack). On SIGINT: drain, print one JSON line of its
    figures, exit."""
    from rgiwm_common import cdr
    from rgiwm_common.contract import time_ns
    from sensor_msgs.msg import JointState

    stop = _stop_flag()
    rclpy, node = _init(f'bench_msgpath_sub_{take}_{os.getpid()}')
    qos = _qos()
    raw = take == 'raw'
    subs = [node.create_subscription(JointState, t, lambda _m: None, qos, raw=raw)
            for t in topics]
    enc = cdr.encoder_codec(WHEEL)
    cmd_codec = cdr.command_codec(WHEEL)
    wait = _wait_set(node, subs)
    try:
        end = time.monotonic() + 30.0
        while any(s.get_publisher_count() < 1 for s in subs):
            if time.monotonic() > end or stop['flag']:
                print('sub: no publisher after 30 s', file=sys.stderr)
                return 3
            time.sleep(0.01)
        print('ready', flush=True)
        takes: dict[int, list[int]] = {}
        decodes: dict[int, list[int]] = {}
        clock = time.perf_counter_ns
        cpu0 = time.process_time()
        n = 0
        idle_since = None
        while True:
            ready = wait(0.05)
            got = False
            for sub in subs:
                if sub.handle.pointer not in ready:
                    continue
                t0 = clock()
                taken = sub.handle.take_message(JointState, raw)
                t1 = clock()
                if taken is None:
                    continue
                got = True
                data = taken[0]
                if raw:
                    decoded = enc.unpack(data) or cmd_codec.unpack(data)
                    t2 = clock()
                    stamp = decoded[0] if decoded else -1
                    _values = decoded[1] if decoded else ()   # read to be timed, not kept
                else:
                    stamp = time_ns(data.header.stamp)
                    _values = (tuple(data.position) if len(data.name) == 2
                               else tuple(data.effort))
                    t2 = clock()
                variant = stamp // 1_000_000_000
                takes.setdefault(variant, []).append(t1 - t0)
                decodes.setdefault(variant, []).append(t2 - t1)
                n += 1
            if got:
                idle_since = None
            elif stop['flag']:
                idle_since = idle_since or time.monotonic()
                if time.monotonic() - idle_since > 0.3:
                    break
        cpu = time.process_time() - cpu0
        print(json.dumps({
            'take': take, 'n': n, 'cpu_us_per_msg': 1e6 * cpu / n if n else None,
            'take_us': {str(v): stats_us(x) for v, x in takes.items()},
            'decode_us': {str(v): stats_us(x) for v, x in decodes.items()}}), flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def role_pong() -> int:
    """The controller without a law, on both paths: an encoder message taken as a message object
    is answered by a refilled command message; one taken raw is decoded by ``cdr`` and answered
    by the codec's bytes. On SIGINT: print its figures per path (one JSON line), exit."""
    from rgiwm_common import cdr
    from sensor_msgs.msg import JointState

    stop = _stop_flag()
    rclpy, node = _init(f'bench_msgpath_pong_{os.getpid()}')
    qos = _qos()
    subs = {p: node.create_subscription(JointState, f'{_enc_topic()}_{p}', lambda _m: None, qos,
                                        raw=p == 'serialized') for p in PATHS}
    pubs = {p: node.create_publisher(JointState, f'{_cmd_topic()}_{p}', qos) for p in PATHS}
    enc = cdr.encoder_codec(WHEEL)
    cmd_codec = cdr.command_codec(WHEEL)
    cmd = JointState(name=[f'{WHEEL}_motor'])
    wait = _wait_set(node, list(subs.values()))
    clock = time.perf_counter_ns
    figs = {p: {'take': [], 'decode': [], 'publish': [], 'cpu': 0.0} for p in PATHS}
    try:
        end = time.monotonic() + 30.0
        while any(s.get_publisher_count() < 1 for s in subs.values()) or any(
                p.get_subscription_count() < 1 for p in pubs.values()):
            if time.monotonic() > end or stop['flag']:
                print('pong: no ping after 30 s', file=sys.stderr)
                return 3
            time.sleep(0.01)
        print('ready', flush=True)
        while not stop['flag']:
            ready = wait(0.05)
            for path, sub in subs.items():
                if sub.handle.pointer not in ready:
                    continue
                serialized = path == 'serialized'
                c0 = time.process_time()
                t0 = clock()
                taken = sub.handle.take_message(JointState, serialized)
                t1 = clock()
                if taken is None:
                    continue
                if serialized:
                    stamp, values = enc.unpack(taken[0])
                    data = cmd_codec.pack(stamp, values[0])
                    t2 = clock()
                    pubs[path].publish(data)
                else:
                    m = taken[0]
                    cmd.header.stamp = m.header.stamp
                    cmd.effort = [m.position[0]]
                    t2 = clock()
                    pubs[path].publish(cmd)
                t3 = clock()
                f = figs[path]
                f['take'].append(t1 - t0)
                f['decode'].append(t2 - t1)
                f['publish'].append(t3 - t2)
                f['cpu'] += time.process_time() - c0
        print(json.dumps({p: {'take_us': stats_us(f['take']),
                              'decode_encode_us': stats_us(f['decode']),
                              'publish_us': stats_us(f['publish']),
                              'cpu_us_per_exchange': 1e6 * f['cpu'] / max(1, len(f['take']))}
                          for p, f in figs.items()}), flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


class Child:
    """A role of this script as a process (same environment: the worker's publication mode)."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE,
                                     text=True)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        line = self.proc.stdout.readline()
        if line.strip() != 'ready':
            raise RuntimeError(f'child {self.proc.args[2:]} did not get ready: {line!r}')

    def stop(self) -> dict | None:
        self.proc.send_signal(signal.SIGINT)
        try:
            out, _ = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return None
        lines = [ln for ln in out.splitlines() if ln.startswith('{')]
        return json.loads(lines[-1]) if lines else None


def _wait_matched(pub, n: int, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while pub.get_subscription_count() != n:
        if time.monotonic() > end:
            raise RuntimeError(f'{pub.topic_name}: {pub.get_subscription_count()} subscribers, '
                               f'expected {n}')
        time.sleep(0.01)
    time.sleep(0.3)   # let the matches settle (both directions)


def role_worker(count: int, period_us: float, pingpong: int) -> int:
    """One publication mode (the environment's): the publish phases with 0, 1, 2 subscribers,
    then the lockstep ping-pong. Prints one JSON line."""
    rclpy, node = _init(f'bench_msgpath_worker_{os.getpid()}')
    try:
        worker = _Worker(node)
        out = {'publish': [worker.publish_phase(label, takes, count, period_us * 1e-6)
                           for label, takes in (('0', []), ('1 message', ['message']),
                                                ('1 raw', ['raw']),
                                                ('2 message + raw', ['message', 'raw']))],
               'pingpong': worker.pingpong(pingpong)}
        print(json.dumps(out), flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


class _Worker:
    """The worker's publisher of encoder samples and its three ways to publish one."""

    def __init__(self, node) -> None:
        from rgiwm_common import cdr
        from rgiwm_common.contract import header_stamp_ns
        from rgiwm_common.contract_ros import to_time_msg
        from sensor_msgs.msg import JointState

        # what the timed loops call, looked up once
        self.to_time_msg, self.header_stamp_ns, self.joint_state = (to_time_msg, header_stamp_ns,
                                                                    JointState)
        self.cmd_codec = cdr.command_codec(WHEEL)
        self.node = node
        self.stop = _stop_flag()
        self.qos = _qos()
        self.pub = node.create_publisher(JointState, _enc_topic(), self.qos)
        self.enc = cdr.encoder_codec(WHEEL)
        self.msg = JointState(name=[f'{WHEEL}_motor', f'{WHEEL}_wheel'])
        self.buf = self.enc.new_buffer()
        self.raw_publish = self.pub.handle.publish_raw

    def publish_phase(self, label: str, takes: list[str], count: int, period_s: float) -> dict:
        """``count`` publishes per variant at ``period_s`` with one subscriber per ``takes``."""
        from rclpy.duration import Duration

        children = [Child('--role', 'sub', '--take', t, '--topics', _enc_topic())
                    for t in takes]
        for c in children:
            c.wait_ready()
        _wait_matched(self.pub, len(children))
        row = {'subscribers': label, 'variants': {}}
        # The variants take turns publish by publish (a change of the machine's load
        # hits all three alike); a subscriber tells them apart by the stamp's seconds.
        prep = {v: [] for v in VARIANTS}
        publ = {v: [] for v in VARIANTS}
        cpu = {v: 0.0 for v in VARIANTS}
        deadline = time.monotonic()
        for k in range(count * len(VARIANTS)):
            if self.stop['flag']:
                raise RuntimeError('interrupted')
            vi = k % len(VARIANTS)
            variant = VARIANTS[vi]
            c0 = time.process_time()
            prepare_ns, publish_ns = self.publish_one(variant,
                                                      (vi + 1) * 1_000_000_000 + k * 1000, k)
            prep[variant].append(prepare_ns)
            publ[variant].append(publish_ns)
            deadline += period_s
            pause = deadline - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            # CPU of the whole process (asynchronous mode: the Fast DDS thread that sends
            # this sample works during the pause) until the next publish.
            cpu[variant] += time.process_time() - c0
        self.pub.wait_for_all_acked(Duration(seconds=5.0))
        for variant in VARIANTS:
            row['variants'][variant] = {
                'prepare_us': stats_us(prep[variant]), 'publish_us': stats_us(publ[variant]),
                'cpu_us_per_publish': 1e6 * cpu[variant] / count}
        time.sleep(0.3)
        row['subscriber_figures'] = [c.stop() for c in children]
        return row

    def publish_one(self, variant: str, stamp: int, k: int) -> tuple[int, int]:
        """Publish sample k one way; (prepare, publish) [ns]."""
        to_time_msg = self.to_time_msg
        clock = time.perf_counter_ns
        x, y = k * 1e-6, -k * 1e-6
        t0 = clock()
        if variant == 'message':
            to_time_msg(stamp, self.msg.header.stamp)
            self.msg.position = [x, y]
            t1 = clock()
            self.pub.publish(self.msg)
        elif variant == 'bytes':
            data = self.enc.pack(stamp, x, y)
            t1 = clock()
            self.pub.publish(data)
        else:
            self.enc.pack_into(self.buf, stamp, x, y)
            t1 = clock()
            self.raw_publish(self.buf)
        t2 = clock()
        return t1 - t0, t2 - t1

    def pingpong(self, pingpong: int) -> list[dict]:
        """Lockstep ping-pong: the message path and the serialized path take turns, exchange
        by exchange, through one pong process; then again with a recorder-like raw reader on
        all four topics."""
        JointState = self.joint_state
        node = self.node
        pubs = {p: node.create_publisher(JointState, f'{_enc_topic()}_{p}', self.qos)
                for p in PATHS}
        subs = {p: node.create_subscription(JointState, f'{_cmd_topic()}_{p}', lambda _m: None,
                                            self.qos, raw=p == 'serialized') for p in PATHS}
        wait = _wait_set(node, list(subs.values()))
        every = ','.join(f'{t}_{p}' for p in PATHS for t in (_enc_topic(), _cmd_topic()))
        rows = []
        for recorder in (False, True):
            children = [Child('--role', 'pong')]
            if recorder:
                children.append(Child('--role', 'sub', '--take', 'raw', '--topics', every))
            rows += self.pingpong_run(recorder, children, pingpong, pubs, subs, wait)
        return rows

    def pingpong_run(self, recorder: bool, children: list, pingpong: int, pubs: dict,
                     subs: dict, wait) -> list[dict]:
        """``pingpong`` exchanges per path with ``children`` running; a row per path."""
        from rclpy.duration import Duration

        for c in children:
            c.wait_ready()
        for p in PATHS:
            _wait_matched(pubs[p], len(children))
        rtt = {p: [] for p in PATHS}
        cpu = {p: 0.0 for p in PATHS}
        for k in range(pingpong * len(PATHS)):
            path = PATHS[k % len(PATHS)]
            stamp = 5 * 1_000_000_000 + k * 1_000_000
            c0 = time.process_time()
            t0 = time.perf_counter_ns()
            self.ping(pubs[path], path == 'serialized', stamp, k)
            self.await_answer(subs[path], path, stamp, wait)
            rtt[path].append(time.perf_counter_ns() - t0)
            cpu[path] += time.process_time() - c0
        for p in PATHS:
            pubs[p].wait_for_all_acked(Duration(seconds=5.0))
        time.sleep(0.3)
        figures = [c.stop() for c in children]
        pong = figures[0] or {}
        return [{'path': p, 'recorder': recorder, 'round_trip_us': stats_us(rtt[p]),
                 'exchanges_per_s': 1e9 / (sum(rtt[p]) / len(rtt[p])),
                 'ping_cpu_us_per_exchange': 1e6 * cpu[p] / pingpong,
                 'pong_us': pong.get(p)} for p in PATHS]

    def ping(self, pub, serialized: bool, stamp: int, k: int) -> None:
        if serialized:
            pub.publish(self.enc.pack(stamp, k * 1e-6, 0.0))
        else:
            self.to_time_msg(stamp, self.msg.header.stamp)
            self.msg.position = [k * 1e-6, 0.0]
            pub.publish(self.msg)

    def await_answer(self, sub, path: str, stamp: int, wait) -> None:
        """Until the pong's command stamped ``stamp`` arrives on ``path``."""
        serialized = path == 'serialized'
        cmd_codec, joint_state = self.cmd_codec, self.joint_state
        answered = False
        while not answered:
            if self.stop['flag']:
                raise RuntimeError('interrupted')
            if sub.handle.pointer not in wait(5.0):
                continue
            taken = sub.handle.take_message(joint_state, serialized)
            if taken is None:
                continue
            if serialized:
                got = cmd_codec.unpack(taken[0])
                answered = got is not None and got[0] == stamp
            else:
                answered = self.header_stamp_ns(taken[0]) == stamp
            if not answered:
                raise RuntimeError(f'ping-pong: unexpected answer on {path}')


# -- the codec in-process ----------------------------------------------------------------------

def bench_codec() -> list[dict]:
    """rclpy serialize/deserialize vs the fixed-layout codec, per message type."""
    from rgiwm_common.contract_ros import to_time_msg
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from rgiwm_interfaces.msg import WheelControllerState, WheelGroundTruth
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from rgiwm_common import cdr

    enc_msg = JointState(name=[f'{WHEEL}_motor', f'{WHEEL}_wheel'], position=[0.1, 0.2])
    cmd_msg = JointState(name=[f'{WHEEL}_motor'], effort=[1.5])
    gt = WheelGroundTruth()
    gt.header.frame_id = WHEEL
    cs = WheelControllerState()
    cs.header.frame_id = WHEEL
    cs.method = 'proposed'
    tw = TwistStamped()
    tw.header.frame_id = 'base_link'
    cases = [
        ('JointState encoders', enc_msg, JointState, cdr.encoder_codec(WHEEL), (0.1, 0.2)),
        ('JointState command', cmd_msg, JointState, cdr.command_codec(WHEEL), (1.5,)),
        ('WheelGroundTruth', gt, WheelGroundTruth, cdr.wheel_ground_truth(WHEEL),
         (0.5,) * 12 + (1,)),
        ('WheelControllerState', cs, WheelControllerState,
         cdr.wheel_controller_state(WHEEL, 'proposed'),
         (7,) + (0.5,) * 10 + (0,) + (0,) + (0.5,) * 4),   # ... limited, phase, pre-meshing figures
        ('TwistStamped', tw, TwistStamped, cdr.twist_stamped(), (1.0,) + (0.0,) * 5),
        ('Clock', Clock(), Clock, cdr.clock(), ()),
    ]
    stamp = 1_234_567_891_011

    def codec_row(label, msg, cls, codec, values) -> dict:
        data = serialize_message(msg)
        buf = codec.new_buffer()
        row = {'message': label, 'size_bytes': codec.size}
        row['serialize_message'] = batch_stats(lambda: serialize_message(msg))
        row['deserialize_message'] = batch_stats(lambda: deserialize_message(data, cls))
        row['cdr_pack'] = batch_stats(lambda: codec.pack(stamp, *values))
        row['cdr_pack_into'] = batch_stats(lambda: codec.pack_into(buf, stamp, *values))
        row['cdr_unpack'] = batch_stats(lambda: codec.unpack(data))
        return row

    rows = [codec_row(*case) for case in cases]
    # The nodes' refill of a reused message (stamp object + one list), for the encoders.
    def refill():
        to_time_msg(1234_567891011, enc_msg.header.stamp)
        enc_msg.position = [0.1, 0.2]
    rows[0]['refill_message'] = batch_stats(refill)
    return rows


# -- report ------------------------------------------------------------------------------------

def _f(x, digits=1) -> str:
    return '-' if x is None else f'{x:.{digits}f}'


def _pp(s: dict) -> str:
    return f'{_f(s["p50_us"])} / {_f(s["p99_us"])}'


def report(res: dict) -> str:
    out = []
    out.append('## codec (in-process, us per op, p50 / p99)')
    out.append('| message | bytes | serialize_message | cdr pack | cdr pack_into | ratio '
               '| deserialize_message | cdr unpack | ratio |')
    out.append('|---|---|---|---|---|---|---|---|---|')
    for r in res['codec']:
        out.append(
            f'| {r["message"]} | {r["size_bytes"]} | {_pp(r["serialize_message"])} | '
            f'{_pp(r["cdr_pack"])} | {_pp(r["cdr_pack_into"])} | '
            f'{r["serialize_message"]["p50_us"] / r["cdr_pack"]["p50_us"]:.1f}x | '
            f'{_pp(r["deserialize_message"])} | {_pp(r["cdr_unpack"])} | '
            f'{r["deserialize_message"]["p50_us"] / r["cdr_unpack"]["p50_us"]:.1f}x |')
    if 'refill_message' in res['codec'][0]:
        out.append(f'refill of the reused encoder message (stamp + position list): '
                   f'{_pp(res["codec"][0]["refill_message"])} us')
    for mode, w in res['modes'].items():
        out.append('')
        out.append(f'## publish, JointState encoders, publication mode {mode} '
                   f'(us per op, p50 / p99; cpu = publisher process, all threads, per publish)')
        out.append('| subscribers | variant | prepare | publish | cpu | publish / bytes '
                   '(p50) |')
        out.append('|---|---|---|---|---|---|')
        for row in w['publish']:
            base = row['variants']['bytes']['publish_us']['p50_us']
            for variant, v in row['variants'].items():
                out.append(f'| {row["subscribers"]} | {variant} | {_pp(v["prepare_us"])} | '
                           f'{_pp(v["publish_us"])} | {_f(v["cpu_us_per_publish"])} | '
                           f'{v["publish_us"]["p50_us"] / base:.2f} |')
        out.append('')
        out.append(f'## take, publication mode {mode} (us per op, p50 / p99, per published '
                   'variant; decode = stamp and positions out of the message / cdr unpack; cpu = '
                   'subscriber process per message, waits included)')
        out.append('| subscribers | subscriber | published as | take | decode | cpu |')
        out.append('|---|---|---|---|---|---|')
        for row in w['publish']:
            for fig in row['subscriber_figures']:
                if not fig:
                    continue
                for vi, variant in enumerate(VARIANTS, start=1):
                    t = fig['take_us'].get(str(vi))
                    d = fig['decode_us'].get(str(vi))
                    if t is None:
                        continue
                    out.append(f'| {row["subscribers"]} | {fig["take"]} | {variant} | '
                               f'{_pp(t)} | {_pp(d)} | {_f(fig["cpu_us_per_msg"])} |')
        out.append('')
        out.append(f'## lockstep ping-pong, publication mode {mode} (one exchange = encoder '
                   'out, command back; us)')
        out.append('| path | recorder | round trip p50 / p99 | exchanges/s (mean) | ping cpu '
                   '| pong take | pong decode+encode | pong publish | pong cpu |')
        out.append('|---|---|---|---|---|---|---|---|---|')
        for p in w['pingpong']:
            pong = p.get('pong_us') or {}
            out.append(f'| {p["path"]} | {"raw reader on all" if p["recorder"] else "none"} | '
                       f'{_pp(p["round_trip_us"])} | {p["exchanges_per_s"]:.0f} | '
                       f'{_f(p["ping_cpu_us_per_exchange"])} | '
                       + (f'{_pp(pong["take_us"])} | {_pp(pong["decode_encode_us"])} | '
                          f'{_pp(pong["publish_us"])} | {_f(pong["cpu_us_per_exchange"])} |'
                          if pong else '- | - | - | - |'))
    out.append('')
    out.append(ratios(res))
    out.append('')
    out.append(prediction(res))
    return '\n'.join(out)


def _pub(w: dict, subs: str, variant: str) -> dict:
    for row in w['publish']:
        if row['subscribers'] == subs:
            return row['variants'][variant]
    raise KeyError(subs)


def _take(w: dict, subs: str, take: str, variant: str = 'message') -> dict | None:
    vi = str(VARIANTS.index(variant) + 1)
    for row in w['publish']:
        if row['subscribers'] == subs:
            for fig in row['subscriber_figures']:
                if fig and fig['take'] == take:
                    return {'take': fig['take_us'][vi], 'decode': fig['decode_us'][vi],
                            'cpu': fig['cpu_us_per_msg']}
    return None


def ratios(res: dict) -> str:
    out = ['## ratios (same run, p50)']
    c = res['codec'][0]
    out.append(f'- JointState encoders: serialize_message / cdr pack = '
               f'{c["serialize_message"]["p50_us"] / c["cdr_pack"]["p50_us"]:.1f}x; '
               f'deserialize_message / cdr unpack = '
               f'{c["deserialize_message"]["p50_us"] / c["cdr_unpack"]["p50_us"]:.1f}x')
    for mode, w in res['modes'].items():
        for subs in ('0', '1 message', '2 message + raw'):
            m = _pub(w, subs, 'message')
            b = _pub(w, subs, 'bytes')
            a = _pub(w, subs, 'bytearray')
            cost_m = m['prepare_us']['p50_us'] + m['publish_us']['p50_us']
            cost_b = b['prepare_us']['p50_us'] + b['publish_us']['p50_us']
            cost_a = a['prepare_us']['p50_us'] + a['publish_us']['p50_us']
            out.append(f'- {mode}, {subs} subscriber(s): refill + publish(msg) {cost_m:.1f} us, '
                       f'pack + publish(bytes) {cost_b:.1f} us ({cost_m / cost_b:.2f}x), '
                       f'pack_into + publish_raw {cost_a:.1f} us ({cost_m / cost_a:.2f}x); '
                       f'process CPU per publish {m["cpu_us_per_publish"]:.1f} / '
                       f'{b["cpu_us_per_publish"]:.1f} / {a["cpu_us_per_publish"]:.1f} us')
        tm = _take(w, '1 message', 'message')
        tr = _take(w, '1 raw', 'raw')
        if tm and tr:
            cm = tm['take']['p50_us'] + tm['decode']['p50_us']
            cr = tr['take']['p50_us'] + tr['decode']['p50_us']
            out.append(f'- {mode}, take: message + fields {cm:.1f} us, raw + unpack {cr:.1f} us '
                       f'({cm / cr:.2f}x); subscriber CPU per message {_f(tm["cpu"])} / '
                       f'{_f(tr["cpu"])} us')
        pp = {(p['path'], p['recorder']): p for p in w['pingpong']}
        for rec in (False, True):
            a, b = pp.get(('message', rec)), pp.get(('serialized', rec))
            if a and b:
                out.append(f'- {mode}, lockstep exchange {"with" if rec else "without"} a '
                           f'recorder: message {a["round_trip_us"]["p50_us"]:.0f} us, '
                           f'serialized {b["round_trip_us"]["p50_us"]:.0f} us '
                           f'({a["round_trip_us"]["p50_us"] / b["round_trip_us"]["p50_us"]:.2f}x)')
    if {'sync', 'async'} <= set(res['modes']):
        s, a = res['modes']['sync'], res['modes']['async']
        for subs in ('1 message', '2 message + raw'):
            for variant in ('message', 'bytes'):
                ps, pa = _pub(s, subs, variant), _pub(a, subs, variant)
                out.append(f'- async / sync, {subs}, {variant}: caller '
                           f'{pa["publish_us"]["p50_us"] / ps["publish_us"]["p50_us"]:.2f}x, '
                           f'process CPU '
                           f'{pa["cpu_us_per_publish"] / ps["cpu_us_per_publish"]:.2f}x')
        for p_s, p_a in zip(s['pingpong'], a['pingpong']):
            out.append(f'- async / sync, lockstep exchange {p_s["path"]}'
                       f'{" + recorder" if p_s["recorder"] else ""}: '
                       f'{p_a["round_trip_us"]["p50_us"] / p_s["round_trip_us"]["p50_us"]:.2f}x')
    return '\n'.join(out)


#: Messages per lockstep step of the graph (2 wheels, /clock every 10th step), by who reads them:
#: (label, messages per step, codec row, readers: 'node' (a node of ours: message or raw by
#: the path), 'rclpy' (always a message: the reference node's time source), 'raw' (recorder)).
STEP_MESSAGES = (
    ('encoders (sim -> controller, recorder)', 2.0, 'JointState encoders', ('node', 'raw')),
    ('commands (controller -> sim, recorder)', 2.0, 'JointState command', ('node', 'raw')),
    ('ground truth (sim -> recorder)', 2.0, 'WheelGroundTruth', ('raw',)),
    ('controller state (controller -> recorder)', 2.0, 'WheelControllerState', ('raw',)),
    ('vehicle velocity (sim -> recorder)', 1.0, 'TwistStamped', ('raw',)),
    ('clock (sim -> reference, recorder)', 0.1, 'Clock', ('rclpy', 'raw')),
)


def _sub_cpu(w: dict, subs: str, take: str) -> float:
    for row in w['publish']:
        if row['subscribers'] == subs:
            for fig in row['subscriber_figures']:
                if fig and fig['take'] == take:
                    return fig['cpu_us_per_msg']
    raise KeyError((subs, take))


def prediction(res: dict) -> str:
    """CPU per lockstep step of the graph's message operations, from this run's figures: every
    message's publisher CPU (all threads, measured per publish with the same number and kind of
    readers; types other than the encoder JointState corrected by the difference of their
    serialization cost) plus every reader's CPU per message (waits and receive thread included).
    Not included: the plant (~7 us), the laws (~3 us each), the nodes' own Python, the bag
    writer. A floor, not a forecast: the graph on 2 cores cannot step faster than CPU / 2."""
    codec = {r['message']: r for r in res['codec']}
    enc = codec['JointState encoders']
    out = ['## prediction: message-path CPU per lockstep step (p50 figures of this run; plant, '
           'laws, node Python and bag writing not included)']
    out.append('| mode | path | CPU per step | / 2 cores | real-time factor bound | vs 5x target '
               '(200 us per step) |')
    out.append('|---|---|---|---|---|---|')
    for mode, w in res['modes'].items():
        for path, batch in (('message', 1), ('serialized', 1), ('serialized', 10)):
            total = 0.0
            for _label, per_step, row, readers in STEP_MESSAGES:
                if readers == ('raw',):
                    per_step /= batch   # recorder-only topics batched (a contract change)
                subs = '2 message + raw' if len(readers) == 2 else '1 raw'
                variant = 'message' if path == 'message' else 'bytes'
                pub = _pub(w, subs, variant)['cpu_us_per_publish']
                if path == 'message':
                    pub += codec[row]['serialize_message']['p50_us'] - \
                        enc['serialize_message']['p50_us']
                else:
                    pub += codec[row]['cdr_pack']['p50_us'] - enc['cdr_pack']['p50_us']
                read = 0.0
                for r in readers:
                    if r == 'raw':
                        read += _sub_cpu(w, subs, 'raw')
                    elif path == 'message' or r == 'rclpy':   # rclpy's time source: messages
                        read += _sub_cpu(w, subs, 'message')
                    else:
                        read += _sub_cpu(w, '2 message + raw', 'raw')
                total += per_step * (pub + read)
            bound = 1000.0 / (total / 2)
            label = path if batch == 1 else (f'{path}, recorder-only topics batched '
                                              f'{batch}:1 (what if)')
            out.append(f'| {mode} | {label} | {total:.0f} us | {total / 2:.0f} us | '
                       f'<= {bound:.1f}x | {bound / 5:.2f} |')
    return '\n'.join(out)


# -- entry -------------------------------------------------------------------------------------

def _cli():
    try:
        from rgiwm_common import cli
    except ImportError:
        sys.path.insert(0, str(ROOT / 'ros_ws' / 'src' / 'rgiwm_common'))
        from rgiwm_common import cli
    return cli


def parse_args(argv: list[str]) -> argparse.Namespace:
    cli = _cli()
    ap = cli.ArgumentParser(prog='bench_msgpath.py', description=__doc__.splitlines()[0])
    ap.add_argument('--count', type=cli.int_range(10, 1_000_000), default=2000,
                    help='publishes per variant and phase, 10..1000000 (default 2000)')
    ap.add_argument('--period-us', type=cli.finite_float(50.0, 100_000.0, unit='us'),
                    default=500.0, help='pace of the publishes [us], 50..100000 (default 500)')
    ap.add_argument('--pingpong', type=cli.int_range(10, 1_000_000), default=2000,
                    help='lockstep exchanges per path, 10..1000000 (default 2000)')
    ap.add_argument('--modes', default='sync,async',
                    help='publication modes, comma-separated: sync, async (default both)')
    ap.add_argument('--quick', action='store_true', help='300 publishes and exchanges each')
    ap.add_argument('--json', type=cli.output_file, default=None, help='write all figures here')
    ap.add_argument('--no-setup', action='store_true', help='skip scripts/setup.sh')
    ap.add_argument('--role', choices=('worker', 'sub', 'pong'), help=argparse.SUPPRESS)
    ap.add_argument('--take', choices=('message', 'raw'), default='message',
                    help=argparse.SUPPRESS)
    ap.add_argument('--topics', default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(',') if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if not modes or bad:
        ap.error(f'argument --modes: {", ".join(bad) or "(empty)"}: allowed sync, async')
    args.modes = modes
    if args.quick:
        args.count = args.pingpong = 300
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.role == 'sub':
        return role_sub(args.take, (args.topics or _enc_topic()).split(','))
    if args.role == 'pong':
        return role_pong()
    if args.role == 'worker':
        return role_worker(args.count, args.period_us, args.pingpong)
    if not os.environ.get('RGIWM_IN_NETNS'):      # scripts/netns.sh: loopback only, env.sh
        if not args.no_setup:
            subprocess.run(['bash', str(ROOT / 'scripts/setup.sh')], check=True,
                           stdout=sys.stderr)
        return subprocess.call(['bash', str(ROOT / 'scripts/netns.sh'), 'python', __file__,
                                *argv, '--no-setup'])
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench_msgpath: ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST', file=sys.stderr)
        return 1
    load0 = os.getloadavg()
    print(f'bench_msgpath: load average {load0[0]:.2f} ({os.cpu_count()} CPUs); codec ...',
          file=sys.stderr, flush=True)
    res = {'codec': bench_codec(), 'modes': {}}
    for mode in args.modes:
        print(f'bench_msgpath: publication mode {mode} ...', file=sys.stderr, flush=True)
        env = dict(os.environ)
        env.pop('RMW_FASTRTPS_PUBLICATION_MODE', None)
        if MODES[mode]:
            env['RMW_FASTRTPS_PUBLICATION_MODE'] = MODES[mode]
        proc = subprocess.Popen(
            [sys.executable, __file__, '--role', 'worker', '--count', str(args.count),
             '--period-us', str(args.period_us), '--pingpong', str(args.pingpong)],
            stdout=subprocess.PIPE, text=True, env=env)
        try:
            out, _ = proc.communicate()
        except KeyboardInterrupt:
            proc.send_signal(signal.SIGINT)
            proc.wait()
            raise
        lines = [ln for ln in out.splitlines() if ln.startswith('{')]
        if proc.returncode != 0 or not lines:
            print(f'bench_msgpath: worker ({mode}) failed with exit code {proc.returncode}',
                  file=sys.stderr)
            return 1
        res['modes'][mode] = json.loads(lines[-1])
    res['load_average'] = {'before': load0, 'after': os.getloadavg()}
    res['cpus'] = os.cpu_count()
    print(report(res))
    print(f'load average before {", ".join(f"{x:.2f}" for x in load0)}, after '
          f'{", ".join(f"{x:.2f}" for x in os.getloadavg())} ({os.cpu_count()} CPUs)')
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
