#!/usr/bin/env python3
"""Real-time mode at 1 kHz (figure 3): latency encoder -> command on the topics.

    scripts/bench_realtime.py [--duration 60] [--ref-duration S] [--no-reference] [--warmup 1]
                              [--fifo P [--fifo-all]] [--nice N] [--affinity]
                              [--controller-executor events] [--controller-gc off]
                              [--profile DIR] [--json FILE] [--logs DIR]

Inside a private network namespace (lo only, DDS on loopback through scripts/env.sh; entered by
itself, or already there under scripts/bench.sh) it runs, one after the other:

1. the **reference**: a bare rclpy ping-pong of sensor_msgs/JointState between two processes at
   1 kHz (``ping`` publishes stamped "encoder" messages on the simulator's deadline loop without
   the physics, ``pong`` answers each with a "command" of the same stamp), measured by the same
   probe: what two rclpy processes cost on this machine right now;
2. the **graph**: the probe (``latency_probe``, rgiwm_bags.latency), the torque-reference
   generator, the two proposed controllers (armed before the simulator starts) and the
   simulator in real-time mode for --duration seconds of wall time.

It prints the probe's figures per wheel on its three clocks (``probe``: its receive times, the
brief's definition; ``dds``: the middleware's reception stamps; ``publish``: from the encoder's
source time stamp to the command's reception, the issue's "published -> received") next to the
targets (p99 <= 500 us, misses <= 0.1 %), the ratio to the reference on the same clock, the
simulator's own loop timing (tick lateness, period jitter; per second from /sim/diagnostics) and
its late commands in the same window, the CPU time of every process and the load average. The
first --warmup seconds after the first answered encoder message (discovery, first calls) are
left out of the figures and counted apart.

Options to try what helps (all off by default: the default measures the nodes as shipped):
--fifo P gives the data-path threads (main thread, Fast DDS shared-memory receive threads)
SCHED_FIFO: simulator and ping P, controllers and pong P+1, probe P+2 (root; the kernel's RT
throttling stays on); --fifo-all also the discovery threads; --nice N every thread;
--affinity pins simulator/ping to CPU 0 and controllers/pong to CPU 1;
--controller-executor events runs the controllers with rclpy's EventsExecutor;
--controller-gc off disables their garbage collector; --profile DIR runs every node under
cProfile. Sets itself up first (scripts/setup.sh; --no-setup skips it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
P99_TARGET_US = 500.0
MISS_TARGET = 0.001
REF_WHEEL = 'bench_ref'
PROFILE_DIR: Path | None = None


# -- the reference ping-pong (run as processes by the bench itself) ---------------------------

def _pingpong(role: str, duration_s: float, period_s: float) -> int:
    """``ping``: the simulator's loop without physics; ``pong``: the controller without a law."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from rgiwm_common.contract import (ENCODERS, MOTOR_TORQUE_COMMAND, encoder_joints,
                                       motor_joint)
    from rgiwm_common.contract_ros import to_time_msg, topic_qos
    from rgiwm_sim.schedule import BUSY_WAIT_S, TickSchedule

    stop = {'flag': False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.update(flag=True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    qos = topic_qos(ENCODERS)      # the contract's 1 kHz QoS (the same for the commands)
    node = rclpy.create_node(f'bench_{role}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    enc_topic, cmd_topic = ENCODERS.name_in(REF_WHEEL), MOTOR_TORQUE_COMMAND.name_in(REF_WHEEL)
    try:
        if role == 'pong':
            pub = node.create_publisher(JointState, cmd_topic, qos)
            cmd = JointState(name=[motor_joint(REF_WHEEL)])

            def answer(msg: JointState) -> None:
                cmd.header.stamp = msg.header.stamp
                cmd.effort = [msg.position[0]]
                pub.publish(cmd)
            node.create_subscription(JointState, enc_topic, answer, qos)
            print('pong: ready', flush=True)
            while not stop['flag']:
                executor.spin_once(timeout_sec=0.05)
            return 0
        pub = node.create_publisher(JointState, enc_topic, qos)
        sub = node.create_subscription(JointState, cmd_topic, lambda msg: None, qos)
        # Wait until the pong and the probe listen (like the graph: controllers armed first).
        end = time.monotonic() + 30.0
        while pub.get_subscription_count() < 2 and not stop['flag']:
            if time.monotonic() > end:
                print('ping: nobody listening after 30 s', file=sys.stderr)
                return 3
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        msg = JointState(name=list(encoder_joints(REF_WHEEL)))
        period_ns = int(round(period_s * 1e9))
        n = int(round(duration_s / period_s))
        late = []
        # The simulator's loop timing without the physics (its schedule, rgiwm_sim.schedule):
        # sleep, busy-wait the last 0.3 ms, take the answers at the tick, the executor every
        # 100 ticks.
        sched = TickSchedule(period_s, max(n, 1), time.monotonic(), busy_wait_s=BUSY_WAIT_S)
        for k in range(n):
            if stop['flag']:
                break
            stamp = k * period_ns
            msg.header.stamp = to_time_msg(stamp)
            msg.position = [float(k), 0.0]
            pub.publish(msg)
            sched.advance()
            if k % 100 == 0:
                executor.spin_once(timeout_sec=0.0)
            tick = sched.wait(time.monotonic, time.sleep)
            late.append(tick - sched.deadline_s)
            while sub.handle.take_message(sub.msg_type, False) is not None:
                pass
        late.sort()
        if late:
            p99 = late[int(0.99 * len(late))]
            print(f'ping: done: {len(late)} steps; tick lateness p50 '
                  f'{late[len(late) // 2] * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max '
                  f'{late[-1] * 1e6:.0f} us', file=sys.stderr, flush=True)
        return 0
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()


# -- processes --------------------------------------------------------------------------------

class Proc:
    """A child started with the project's environment; output to log files."""

    def __init__(self, name: str, argv: list[str], logdir: Path) -> None:
        self.name = name
        self.out_path, self.err_path = logdir / f'{name}.out', logdir / f'{name}.err'
        self._out, self._err = open(self.out_path, 'w'), open(self.err_path, 'w')
        self.p = subprocess.Popen(argv, stdout=self._out, stderr=self._err, cwd=ROOT)
        self.cpu_s: float | None = None

    def out(self) -> str:
        return self.out_path.read_text()

    def err(self) -> str:
        return self.err_path.read_text()

    def wait_line(self, pattern: str, timeout_s: float, stream: str = 'out') -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            text = self.out() if stream == 'out' else self.err()
            m = re.search(pattern, text, re.M)
            if m:
                return m.group(0)
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f'{self.name}: no "{pattern}" within {timeout_s:g} s (rc '
                           f'{self.p.poll()}); stderr:\n{self.err()[-2000:]}')

    def sample_cpu(self) -> None:
        """CPU time (user + system) of the process so far [s], from /proc."""
        try:
            fields = Path(f'/proc/{self.p.pid}/stat').read_text().rsplit(')', 1)[1].split()
            self.cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
        except (OSError, IndexError, ValueError):
            pass

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGINT, wait, SIGKILL as a last resort; returns the exit code."""
        if self.p.poll() is None:
            self.sample_cpu()
            self.p.send_signal(signal.SIGINT)
        try:
            rc = self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            rc = self.p.wait(5)
            print(f'bench: {self.name} needed SIGKILL', file=sys.stderr)
        self._out.close()
        self._err.close()
        return rc

    def tune(self, args: argparse.Namespace, cpus: list[int] | None, above: int = 0,
             main_thread: bool = True) -> None:
        """Apply the affinity / priority options to the process's threads.

        Affinity and nice apply to every thread. SCHED_FIFO (--fifo P, plus ``above``: the
        answering side, controllers and pong, +1, preempts the loop that busy-waits, sim and
        ping, +0; the probe, +2, takes its time stamps before either) only to the data path: the
        main thread
        (executor, callbacks, the simulator's loop) and Fast DDS's shared-memory receive threads
        (``dds.shm.<port>``); discovery (``dds.udp.*``, ``dds.ev.*``, ``dds.asyn.*``) stays at
        normal priority: at real-time priority its bursts stalled the loops for ~100 ms. With
        ``main_thread=False`` (the probe) only the receive threads: they take the DDS time
        stamps; the probe's Python work (~40 % of a CPU at real-time priority, where it wakes
        for every message) stays out of the real-time budget (RT throttling was hit otherwise).
        """
        for tid in [int(t) for t in os.listdir(f'/proc/{self.p.pid}/task')]:
            try:
                comm = Path(f'/proc/{self.p.pid}/task/{tid}/comm').read_text().strip()
                if cpus is not None:
                    os.sched_setaffinity(tid, cpus)
                if args.nice is not None:
                    os.setpriority(os.PRIO_PROCESS, tid, args.nice)
                data_path = (main_thread and tid == self.p.pid) or (
                    comm.startswith('dds.shm.') and comm != 'dds.shm.wdog')
                if args.fifo is not None and (data_path or args.fifo_all):
                    os.sched_setscheduler(tid, os.SCHED_FIFO,
                                          os.sched_param(args.fifo + above))
            except (PermissionError, ProcessLookupError, FileNotFoundError) as err:
                print(f'bench: {self.name}: {err}', file=sys.stderr)


def _exe(package: str, name: str) -> str:
    path = ROOT / 'ros_ws' / 'install' / package / 'lib' / package / name
    if not path.exists():
        raise RuntimeError(f'{path} is missing: run scripts/setup.sh')
    return str(path)


#: Experiment (--controller-executor events): the controller node unchanged, but run by rclpy's
#: EventsExecutor instead of the SingleThreadedExecutor (RGIWM_EXECUTOR=events where
#: rgiwm_common.noderun reads it, else by replacing the class run_node builds).
_EVENTS_CONTROLLER = (
    'import os, sys; import rgiwm_common.noderun as nr; '
    'from rclpy.experimental import EventsExecutor\n'
    'if not hasattr(nr, "make_executor"): nr.SingleThreadedExecutor = EventsExecutor\n'
    'os.environ["RGIWM_EXECUTOR"] = "events"; '
    'from rgiwm_control.nodes import controller_main; sys.exit(controller_main())')
#: Experiment (--controller-gc off): the controller with the garbage collector disabled.
_NO_GC = 'import gc; gc.disable(); '
_PLAIN_CONTROLLER = ('import sys; from rgiwm_control.nodes import controller_main; '
                     'sys.exit(controller_main())')


def _controller_cmd(args) -> list[str]:
    pre = _NO_GC if args.controller_gc == 'off' else ''
    if args.controller_executor == 'events':
        return [sys.executable, '-c', pre + _EVENTS_CONTROLLER]
    if pre:
        return [sys.executable, '-c', pre + _PLAIN_CONTROLLER]
    return [_exe('rgiwm_control', 'controller_node')]


def _probe_argv(args, wheels: list[str], json_path: Path, *extra: str) -> list[str]:
    argv = [_exe('rgiwm_bags', 'latency_probe'), '--wheels', *wheels, '--period-s', '0.001',
            '--idle-stop-s', '2', '--json', str(json_path), '--executor', args.probe_executor,
            '--raw', str(json_path.with_suffix('.npz')), '--warmup-s', str(args.warmup), *extra]
    return argv


class Run:
    """The processes of one measurement, stopped in order whatever happens."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: list[Proc] = []

    def start(self, name: str, argv: list[str]) -> Proc:
        if PROFILE_DIR:   # every node under cProfile (--profile DIR)
            argv = [sys.executable, '-m', 'cProfile', '-o', str(PROFILE_DIR / f'{name}.prof'),
                    *argv]
        proc = Proc(name, argv, self.logdir)
        self.procs.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            proc.stop()


def _load() -> str:
    return ', '.join(f'{x:.2f}' for x in os.getloadavg())


def _cpu_table(procs: list[Proc], wall_s: float) -> str:
    return ', '.join(f'{p.name} {p.cpu_s:.1f} s ({100 * p.cpu_s / wall_s:.0f} %)'
                     for p in procs if p.cpu_s is not None)


def run_reference(args, logdir: Path) -> dict:
    """The bare ping-pong, measured by the probe."""
    run = Run(logdir)
    me = [sys.executable, str(Path(__file__).resolve())]
    try:
        probe = run.start('ref_probe', _probe_argv(args, [REF_WHEEL], logdir / 'ref_probe.json'))
        probe.wait_line(r'latency_probe: ready', 30)
        pong = run.start('ref_pong', [*me, '--role', 'pong'])
        pong.wait_line('pong: ready', 30)
        ping = run.start('ref_ping', [*me, '--role', 'ping', '--duration', str(args.ref_duration)])
        time.sleep(0.3)
        for proc, cpus, above in ((ping, [0], 0), (pong, [1], 1), (probe, None, 2)):
            if proc.p.poll() is None:
                proc.tune(args, cpus if args.affinity else None, above, proc is not probe)
        t0 = time.monotonic()
        end = t0 + args.ref_duration + 60
        while ping.p.poll() is None and time.monotonic() < end:
            for proc in (ping, pong, probe):
                proc.sample_cpu()
            time.sleep(0.2)
        ping.wait_line(r'ping: done.*', 5, stream='err')
        wall = time.monotonic() - t0
        pong.sample_cpu()
        probe.wait_line(r'^\{.*', 30)
        probe.sample_cpu()
    finally:
        run.stop_all()
    data = json.loads((logdir / 'ref_probe.json').read_text())
    data['ping'] = re.search(r'ping: done.*', ping.err()).group(0)
    data['cpu'] = _cpu_table([ping, pong, probe], wall)
    return data


def run_graph(args, logdir: Path) -> dict:
    """Reference generator, two controllers, the probe, the real-time simulator."""
    cfg = ROOT / 'ros_ws' / 'src'
    scenario = cfg / 'rgiwm_control/config/paper_start.yaml'
    controller = cfg / 'rgiwm_control/config/controller.yaml'
    plant = cfg / 'rgiwm_sim/config/plant.yaml'
    _cli()   # rgiwm_common importable, also before scripts/env.sh
    from rgiwm_common.contract import SIM_DIAGNOSTICS, WHEELS
    wheels = list(WHEELS)
    run = Run(logdir)
    try:
        probe = run.start('probe', _probe_argv(args, wheels, logdir / 'probe.json',
                                               '--diagnostics', SIM_DIAGNOSTICS.name()))
        probe.wait_line(r'latency_probe: ready', 30)
        run.start('reference', [_exe('rgiwm_control', 'reference_node'), '--ros-args',
                                '-p', f'params_file:={scenario}', '-p', 'method:=proposed',
                                '-p', 'use_sim_time:=true'])
        ctrls = [run.start(f'controller_{w}', [
            *_controller_cmd(args), '--ros-args', '-r', f'__ns:=/{w}',
            '-p', f'params_file:={controller}', '-p', 'method:=proposed']) for w in wheels]
        for c in ctrls:
            c.wait_line(r'armed', 60, stream='err')
        sim = run.start('sim', [_exe('rgiwm_sim', 'sim_node'), '--ros-args',
                                '-p', f'params_file:={plant}', '-p', 'mode:=realtime',
                                '-p', f'duration_s:={args.duration}'])
        sim.wait_line(r'realtime simulation', 60, stream='err')
        for proc, cpus, above in ((sim, [0], 0), (ctrls[0], [1], 1), (ctrls[1], [1], 1),
                                  (probe, None, 2)):
            proc.tune(args, cpus if args.affinity else None, above, proc is not probe)
        t0 = time.monotonic()
        end = t0 + args.duration + 120
        while sim.p.poll() is None and time.monotonic() < end:
            for proc in (sim, *ctrls, probe):
                proc.sample_cpu()   # the last sample before the sim ends is its CPU time
            time.sleep(0.2)
        wall = time.monotonic() - t0
        for c in ctrls:
            c.sample_cpu()
        probe.wait_line(r'^\{.*', 30)
        probe.sample_cpu()
        sim_rc = sim.p.returncode
    finally:
        run.stop_all()
    if sim_rc != 0:
        raise RuntimeError(f'sim_node failed (rc {sim_rc}):\n{sim.err()[-2000:]}')
    data = json.loads((logdir / 'probe.json').read_text())
    done = re.search(r'done: .*', sim.err())
    data['sim'] = done.group(0) if done else '(no done line)'
    data['cpu'] = _cpu_table([sim, *ctrls, probe], wall)
    return data


def _row(data: dict, clock: str, wheel: str) -> dict:
    return data['clocks'][clock][wheel]


def _verdict(r: dict) -> str:
    p99, rate = r['latency']['p99_us'], r['miss_rate']
    if p99 is None or rate is None:
        return 'NOT MEASURED'
    ok = p99 <= P99_TARGET_US and rate <= MISS_TARGET
    return 'meets the targets' if ok else 'MISSES the targets'


def _window_line(data: dict) -> str:
    parts = []
    for w in data['wheels']:
        r = _row(data, 'probe', w)
        parts.append(f'{w}: {r["encoders_n"]} judged from stamp '
                     f'{r["window_start_stamp_ns"] * 1e-9:.3f} s ({r["before_first_answer_n"]} '
                     f'before the first answer, {r["warmup_n"]} in the warm-up left out), '
                     f'{r["encoder_gaps_n"]} encoder messages the probe lost, '
                     f'{r["negative_n"]} negative on the probe clock')
    return 'window: ' + '; '.join(parts)


def _sim_loop_lines(graph: dict) -> list[str]:
    """The simulator's own timing per second (rgiwm_sim/loop on /sim/diagnostics) and its late
    commands inside the probe's window."""
    loop = [m['status']['rgiwm_sim/loop'] for m in graph.get('diagnostics', [])
            if 'rgiwm_sim/loop' in m['status']]
    if not loop:
        return ['simulator loop: no rgiwm_sim/loop diagnostics received']
    lat_max = [float(v['tick_lateness_max_us']) for v in loop]
    lat_p99 = [float(v['tick_lateness_p99_us']) for v in loop]
    jit_p99 = [float(v.get('period_jitter_p99_us', 'nan')) for v in loop]
    worst = max(range(len(loop)), key=lambda i: lat_max[i])
    lines = [f'simulator loop, per second ({len(loop)} s): tick lateness p99 median '
             f'{sorted(lat_p99)[len(lat_p99) // 2]:.0f} us, max of the p99s {max(lat_p99):.0f} us,'
             f' worst tick {lat_max[worst]:.0f} us (second ending at step '
             f'{loop[worst]["steps"]}); period jitter p99 median '
             f'{sorted(jit_p99)[len(jit_p99) // 2]:.0f} us']
    start_step = min(_row(graph, 'probe', w)['window_start_stamp_ns'] for w in graph['wheels'])
    start_step = start_step // graph['period_ns']
    for w in graph['wheels']:
        name = f'rgiwm_sim/{w}'
        counters = [(int(m['status'][name]['steps']), int(m['status'][name]['late_commands']))
                    for m in graph['diagnostics'] if name in m['status']]
        inside = [c for c in counters if c[0] >= start_step]
        steps = inside[-1][0] - inside[0][0] if len(inside) >= 2 else 0
        if steps > 0:                  # two diagnostics a second apart inside the window
            late = inside[-1][1] - inside[0][1]
            lines.append(f'simulator, {w}: {late} late commands in {steps} ticks from step '
                         f'{inside[0][0]} ({100 * late / steps:.3f} %; the command was not there '
                         'at the next tick)')
    return lines


def report(graph: dict | None, ref: dict | None, fifo: bool = False) -> str:
    """The figures as text: tables per clock, the simulator's timing, the verdicts and ratios."""
    from rgiwm_bags.latency import format_report
    out = []
    if ref is not None:
        out += ['== reference: bare rclpy JointState ping-pong at 1 kHz, same probe ==',
                format_report(ref), _window_line(ref), ref['ping'], f'CPU: {ref["cpu"]}', '']
    if graph is not None:
        out += ['== graph: real-time simulator, two proposed controllers, reference generator ==',
                format_report(graph, P99_TARGET_US, MISS_TARGET), _window_line(graph),
                f'simulator: {graph["sim"]}', *_sim_loop_lines(graph),
                f'CPU: {graph["cpu"]}', '',
                '== figure 3 (latency encoder -> command; probe = the probe\'s receive times, '
                'publish = from the encoder\'s source time stamp) ==']
        if fifo:
            out.append('(with --fifo the probe\'s callbacks run at normal priority: its receive '
                       'times lag under load; publish and dds come from its DDS receive threads, '
                       'which run at real-time priority)')
        for clock in ('probe', 'publish'):
            for w in graph['wheels']:
                r = _row(graph, clock, w)
                lat = r['latency']
                if lat['p99_us'] is None:
                    out.append(f'{clock:8s} {w}: NOT MEASURED')
                    continue
                line = (f'{clock:8s} {w}: p50 {lat["p50_us"]:.0f} us, p99 {lat["p99_us"]:.0f} us '
                        f'(target <= {P99_TARGET_US:g}), max {lat["max_us"]:.0f} us, misses '
                        f'{r["misses_n"]} of {r["encoders_n"]} = {100 * r["miss_rate"]:.3f} % '
                        f'(target <= {100 * MISS_TARGET:g} %): {_verdict(r)}')
                if ref is not None:
                    q = _row(ref, clock, REF_WHEEL)['latency']
                    if q['p50_us'] and q['p99_us']:
                        line += (f'; / reference: p50 {lat["p50_us"] / q["p50_us"]:.2f}x, '
                                 f'p99 {lat["p99_us"] / q["p99_us"]:.2f}x')
                out.append(line)
    return '\n'.join(out)


def _cli():
    """rgiwm_common.cli, also when this script runs before scripts/env.sh (it sets itself up)."""
    try:
        from rgiwm_common import cli
    except ImportError:
        sys.path.insert(0, str(ROOT / 'ros_ws' / 'src' / 'rgiwm_common'))
        from rgiwm_common import cli
    return cli


#: Bounds of the arguments.
MAX_DURATION_S = 3600.0


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The command line; a bad value exits 2 with one line naming the argument (before any
    set-up or process is started)."""
    cli = _cli()
    seconds = cli.finite_float(0.0, MAX_DURATION_S, lo_open=True, unit='s')
    ap = cli.ArgumentParser(prog='bench_realtime.py', description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=seconds, default=60.0,
                    help=f'graph run [s], in (0, {MAX_DURATION_S:g}] (default 60)')
    ap.add_argument('--ref-duration', type=seconds, default=None,
                    help='reference ping-pong [s] (default: --duration)')
    ap.add_argument('--warmup', type=cli.finite_float(0.0, MAX_DURATION_S, unit='s'), default=1.0,
                    help='start-up left out of the figures [s], below --duration (reported '
                         'apart; default 1)')
    ap.add_argument('--no-reference', action='store_true', help='skip the reference')
    ap.add_argument('--no-graph', action='store_true', help='only the reference')
    ap.add_argument('--affinity', action='store_true',
                    help='pin sim (and ping) to CPU 0, controllers (and pong) to CPU 1')
    ap.add_argument('--nice', type=cli.int_range(-20, 19), default=None,
                    help='nice value of every process, -20..19 (root)')
    ap.add_argument('--fifo', type=cli.int_range(1, 97), default=None,
                    help='SCHED_FIFO priority of every process, 1..97 (the probe gets P+2; root)')
    ap.add_argument('--fifo-all', action='store_true',
                    help='with --fifo: every thread real-time, discovery too (for comparison)')
    ap.add_argument('--controller-executor', choices=('single', 'events'), default='single',
                    help="experiment: events runs the controllers with rclpy's EventsExecutor")
    ap.add_argument('--controller-gc', choices=('on', 'off'), default='on',
                    help='experiment: off disables the garbage collector in the controllers')
    ap.add_argument('--probe-executor', choices=('waitset', 'single'), default='waitset')
    ap.add_argument('--json', type=cli.output_file, default=None, help='write all figures here')
    ap.add_argument('--logs', type=Path, default=None,
                    help='log directory (default /tmp/rgiwm_bench_realtime_<time>)')
    ap.add_argument('--profile', type=Path, default=None, metavar='DIR',
                    help='run every node under cProfile, profiles into DIR (slows them down)')
    ap.add_argument('--no-setup', action='store_true', help='skip scripts/setup.sh')
    ap.add_argument('--role', choices=('ping', 'pong'), help=argparse.SUPPRESS)
    ap.add_argument('--period', type=cli.finite_float(0.0, 1.0, lo_open=True, unit='s'),
                    default=0.001, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.ref_duration is None:
        args.ref_duration = args.duration
    if not args.warmup < min(args.duration, args.ref_duration):
        ap.error(f'argument --warmup: must be below --duration and --ref-duration, got '
                 f'{args.warmup:g}')
    for name in ('logs', 'profile'):
        path = getattr(args, name)
        if path is not None and path.exists() and not path.is_dir():
            ap.error(f'argument --{name}: {path} exists and is not a directory')
    if args.fifo_all and args.fifo is None:
        ap.error('argument --fifo-all: needs --fifo')
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.role:
        return _pingpong(args.role, args.duration, args.period)
    if not os.environ.get('RGIWM_IN_NETNS'):      # scripts/netns.sh: loopback only, env.sh
        if not args.no_setup:
            subprocess.run(['bash', str(ROOT / 'scripts/setup.sh')], check=True,
                           stdout=sys.stderr)
        return subprocess.call(['bash', str(ROOT / 'scripts/netns.sh'), 'python', __file__,
                                *argv, '--no-setup'])
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench_realtime: ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST', file=sys.stderr)
        return 1
    logdir = args.logs or Path(f'/tmp/rgiwm_bench_realtime_{time.strftime("%Y%m%d-%H%M%S")}')
    logdir.mkdir(parents=True, exist_ok=True)
    if args.profile:
        global PROFILE_DIR
        PROFILE_DIR = args.profile.resolve()
        PROFILE_DIR.mkdir(parents=True, exist_ok=True)
    print(f'bench_realtime: load average before {_load()} ({os.cpu_count()} CPUs); logs in '
          f'{logdir}', file=sys.stderr, flush=True)
    ref = graph = None
    try:
        if not args.no_reference:
            print(f'bench_realtime: reference ping-pong, {args.ref_duration:g} s ...',
                  file=sys.stderr, flush=True)
            ref = run_reference(args, logdir)
        if not args.no_graph:
            print(f'bench_realtime: graph in real-time mode, {args.duration:g} s ...',
                  file=sys.stderr, flush=True)
            graph = run_graph(args, logdir)
    except RuntimeError as err:
        print(f'bench_realtime: {err}', file=sys.stderr)
        return 1
    print(report(graph, ref, args.fifo is not None and not args.fifo_all))
    fifo = f'{args.fifo}{" (all threads)" if args.fifo_all else ""}'
    print(f'load average after: {_load()} ({os.cpu_count()} CPUs); options: affinity '
          f'{args.affinity}, nice {args.nice}, fifo {fifo}, probe executor '
          f'{args.probe_executor}, controller executor {args.controller_executor}, '
          f'controller gc {args.controller_gc}')
    if args.json:
        args.json.write_text(json.dumps({'graph': graph, 'reference': ref,
                                         'load_average': os.getloadavg()}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
