"""``rgiwm_launch``: the graph launcher's command line.

    rgiwm_launch check --scenario F --plant F --controller F [--duration S] [--methods LIST]
        validate the arguments and the files against each other; prints
        "<scenario name> <duration s>" on stdout; exit 2 with one line on any problem
    rgiwm_launch sim --method M --bag DIR --log-dir DIR [--scenario F] [--plant F]
                     [--controller F] [--duration S] [--domain-id N] [--dry-run]
        one run of the lockstep simulator graph (rgiwm_launch.graph.sim_graph); exit codes in
        rgiwm_launch.policy

    rgiwm_launch compare --bags-dir DIR [files] [--duration S] [--methods LIST]
                         [--domain-id N] [--in-turn] [--prog NAME]
        the main job (scripts/sim.sh): one ``sim`` launcher per method, at the same time on
        domains of their own (in turn with --in-turn or --domain-id), then the report
        (rgiwm_launch.compare); Ctrl-C stops every run in order, exit 130

    rgiwm_launch lab --method M --bag DIR --log-dir DIR [files] [--duration S]
                     [--mode lockstep|realtime] [--interface I] [--channel C] [--dry-run]
        one run through the CAN path: CAN bridge + fake car (rgiwm_launch.graph.lab_graph);
        default bus udp_multicast 239.74.163.2 (only inside a private network namespace)
    rgiwm_launch car --method M --bag DIR --log-dir DIR [files] [--duration S]
                     [--interface I] [--channel C] [--encoder-wait S] [--dry-run]
        one run on the car: the CAN bridge on a real bus (rgiwm_launch.graph.car_graph);
        refused (exit 2) when the interface or channel does not exist or is down, or when no
        encoder samples arrive within --encoder-wait s after the bridge opened the bus

Inside the project's network namespace and environment (scripts/env.sh), as every node.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from collections.abc import Sequence

from rgiwm_common.contract import ENCODERS, GROUND_TRUTH
from rgiwm_common.plant_params import load_plant_params

from rgiwm_launch.cliargs import (MAX_DURATION_S, ArgumentError, parse_domain_id, parse_duration,
                                  parse_methods)
from rgiwm_launch.policy import (EXIT_BAD_INPUT, EXIT_EMERGENCY_STOP, EXIT_INTERRUPTED, EXIT_OK,
                                 EXIT_PROCESS_FAILED, Failure, bag_problem)

__all__ = ['main']

PROG = 'rgiwm_launch'
#: The shortest run [control periods]: 100 (0.1 s at 1 kHz), see _duration.
MIN_RUN_PERIODS = 100


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2."""

    def error(self, message: str):
        print(f'{self.prog}: {message} (see --help)', file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)


def _default(package: str, *parts: str) -> Path:
    root = Path(os.environ.get('RGIWM_ROOT', Path(__file__).resolve().parents[4]))
    return root / 'ros_ws' / 'src' / package / Path(*parts)


def executable(package: str, name: str) -> str:
    """Path of an installed ament_python entry point (install/<pkg>/lib/<pkg>/<name>)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    root = os.environ.get('RGIWM_ROOT')
    if root:
        prefixes.append(str(Path(root) / 'ros_ws' / 'install' / package))
    for prefix in prefixes:
        path = Path(prefix) / 'lib' / package / name
        if path.is_file():
            return str(path)
    raise ArgumentError(f'{package}/{name}: not installed (run scripts/setup.sh)')


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog=PROG, description='Start, watch and stop the rgiwm node graph.')
    sub = ap.add_subparsers(dest='command', required=True, parser_class=_Parser)

    def files(p: argparse.ArgumentParser) -> None:
        p.add_argument('--scenario', type=Path,
                       default=_default('rgiwm_control', 'config', 'paper_start.yaml'))
        p.add_argument('--plant', type=Path,
                       default=_default('rgiwm_sim', 'config', 'plant.yaml'))
        p.add_argument('--controller', type=Path,
                       default=_default('rgiwm_control', 'config', 'controller.yaml'))
        p.add_argument('--duration', default=None,
                       help=f's of simulation time, 0 < S <= {MAX_DURATION_S:g} (default: the '
                            "scenario's duration_s)")

    check = sub.add_parser('check', help='validate the arguments and the files')
    files(check)
    check.add_argument('--methods', default='conventional proposed')
    check.add_argument('--can', nargs=3, metavar=('BACKEND', 'INTERFACE', 'CHANNEL'),
                       help='also check the CAN bus of a lab or car run (exists, is up) and '
                            'the bridge\'s (and in the lab the fake car\'s) parameter files as '
                            'that run composes them')
    check.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                       help='with --can lab: the lab run\'s mode (default lockstep)')
    check.add_argument('--bridge-params', type=Path,
                       default=_default('rgiwm_can_bridge', 'config', 'can_bridge.yaml'),
                       help='with --can: the bridge\'s parameter file the run starts from')
    check.add_argument('--car-params', type=Path,
                       default=_default('rgiwm_lab', 'config', 'fake_car.yaml'),
                       help='with --can lab: the fake car\'s parameter file')

    sim = sub.add_parser('sim', help='one run of the lockstep simulator graph')
    files(sim)
    sim.add_argument('--method', required=True)
    sim.add_argument('--bag', type=Path, required=True, help='bag directory to create')
    sim.add_argument('--log-dir', type=Path, required=True, help='one <process>.log each')
    sim.add_argument('--domain-id', default=None,
                     help='ROS domain ID 0..101 (default: a free one of 60..101, locked)')
    sim.add_argument('--prefix', default=None, help='prefix of echoed lines (default [METHOD])')
    sim.add_argument('--ready-timeout', type=float, default=60.0,
                     help='s to wait for the recorder to subscribe (default 60)')
    sim.add_argument('--dry-run', action='store_true',
                     help='print the process table and the expected publishers, start nothing')

    cmp = sub.add_parser('compare', help='the main job: every method\'s sim run, then the report')
    files(cmp)
    cmp.add_argument('--methods', default='conventional proposed')
    cmp.add_argument('--bags-dir', type=Path, required=True,
                     help='where the bags and the session directory go')
    cmp.add_argument('--domain-id', default=None,
                     help='one ROS domain ID for every run (the runs then go in turn)')
    cmp.add_argument('--in-turn', action='store_true',
                     help='the methods one after the other (default: at the same time)')
    cmp.add_argument('--prog', default=f'{PROG} compare', help='name in its own lines')

    for name, interface, channel, what in (
            ('lab', 'udp_multicast', '239.74.163.2', 'CAN bridge + fake car on a lab bus'),
            ('car', 'socketcan', 'can0', 'the CAN bridge on the car\'s bus')):
        p = sub.add_parser(name, help=f'one run through the CAN path: {what}')
        files(p)
        p.add_argument('--method', required=True)
        p.add_argument('--bag', type=Path, required=True, help='bag directory to create')
        p.add_argument('--log-dir', type=Path, required=True,
                       help='one <process>.log each, and the run\'s parameter files')
        p.add_argument('--domain-id', default=None)
        p.add_argument('--prefix', default=None)
        p.add_argument('--ready-timeout', type=float, default=60.0)
        p.add_argument('--dry-run', action='store_true',
                       help='print the process table and the expected publishers, start nothing')
        p.add_argument('--interface', default=interface, help=f'python-can interface '
                       f'(default {interface})')
        p.add_argument('--channel', default=channel, help=f'default {channel}')
        p.add_argument('--bridge-params', type=Path,
                       default=_default('rgiwm_can_bridge', 'config', 'can_bridge.yaml'),
                       help='the bridge\'s parameter file to start from (bus and time source '
                            'are set by the launcher)')
        p.add_argument('--priority', choices=('none', 'fifo'), default=None,
                       help='SCHED_FIFO on the data path of the real-time paths (lab --mode '
                            'realtime, car) once the run is on (rgiwm_launch.priority); '
                            'default none (measured, docs/can.md)')
        if name == 'lab':
            p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
            p.add_argument('--car-params', type=Path,
                           default=_default('rgiwm_lab', 'config', 'fake_car.yaml'))
        else:
            p.add_argument('--encoder-wait', default='2.0',
                           help='s the bridge waits for encoder samples of every wheel after '
                                'opening the bus, 0 < S <= 60 (default 2)')
    return ap


def _files(args) -> tuple:
    from rgiwm_launch.checks import check_run_files, load_run_files
    for flag in ('scenario', 'plant', 'controller'):
        path = getattr(args, flag)
        if not path.is_file():
            raise ArgumentError(f'--{flag}: no such file: {path}')
    files = load_run_files(args.scenario.resolve(), args.plant.resolve(),
                           args.controller.resolve())
    return files, check_run_files


def _duration(args, files) -> float:
    """The run's length [s]: --duration, else the scenario's; at least MIN_RUN_PERIODS control
    periods of the plant: the report's shortest window (an impact's, 0.1 s) and a full message
    of every recorder batch size (recorder_batch_steps <= 100). Shorter runs had nothing to
    report: 1e-9 s ran no step (the report died on the empty bag), 1 ms one step (its rerun
    views had no samples to scale)."""
    period = files.plant.control_period_s
    shortest = MIN_RUN_PERIODS * period
    why = (f'{MIN_RUN_PERIODS} control periods ({files.plant_file}: plant.control_period_s = '
           f'{period:g} s), the shortest run the report has figures for (the impact window, a '
           'full recorder batch)')
    enough = shortest * (1.0 - 1e-9)   # 0.1 given for 100 x 1 ms is enough
    if args.duration is None:
        d = files.scenario.duration_s
        if not d <= MAX_DURATION_S:
            raise ArgumentError(f'{files.scenario_file}: scenario.duration_s: must be <= '
                                f'{MAX_DURATION_S:g} for a run of the node graph, got {d:g} '
                                '(or give --duration)')
        if not d >= enough:
            raise ArgumentError(f'{files.scenario_file}: scenario.duration_s: must be >= '
                                f'{shortest:g} s, {why}, got {d:g} (or give --duration)')
        return d
    d = parse_duration(args.duration)
    if not d >= enough:
        raise ArgumentError(f'--duration: must be >= {shortest:g} s, {why}, '
                            f'got {args.duration!r}')
    return d


def _check(args) -> int:
    methods = parse_methods(args.methods)
    files, check_run_files = _files(args)
    for method in methods:
        check_run_files(files, method)
    duration = _duration(args, files)
    if args.can:
        from rgiwm_launch.checks import check_can_bus
        backend, interface, channel = args.can
        if backend not in ('lab', 'car'):
            raise ArgumentError(f'--can: backend must be lab or car, got {backend!r}')
        check_can_bus(interface, channel, backend == 'lab')
        # The bridge's (and the fake car's) files as the run composes them, through their own
        # readers: a bad value is one line here, before any node of any run starts.
        import tempfile
        with tempfile.TemporaryDirectory(prefix='rgiwm_check_') as tmp:
            _can_files(Path(tmp), args.bridge_params,
                       args.car_params if backend == 'lab' else None, interface, channel,
                       args.mode if backend == 'lab' else 'realtime', backend == 'lab',
                       files.plant.control_period_s, 2.0, files.controller_file)
    print(f'{files.scenario.name} {duration:g}')
    return EXIT_OK


def _compare(args) -> int:
    import time
    from rgiwm_launch.compare import run_comparison, session_paths
    methods = parse_methods(args.methods)
    files, check_run_files = _files(args)
    for method in methods:
        check_run_files(files, method)
    duration = _duration(args, files)
    if args.domain_id is not None:
        parse_domain_id(args.domain_id)
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        if not stop.is_set():
            print(f'{args.prog}: {signal.Signals(signum).name}: stopping every run in order',
                  file=sys.stderr, flush=True)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    session, bags = session_paths(args.bags_dir.resolve(), time.strftime('%Y%m%d-%H%M%S'),
                                  files.scenario.name, methods)
    common = ['--scenario', str(files.scenario_file), '--plant', str(files.plant_file),
              '--controller', str(files.controller_file), '--duration', f'{duration:g}']
    if args.domain_id is not None:
        common += ['--domain-id', args.domain_id]

    def launcher(method: str, bag: Path, log_dir: Path) -> list[str]:
        return [sys.executable, '-m', 'rgiwm_launch', 'sim', '--method', method, *common,
                '--bag', str(bag), '--log-dir', str(log_dir)]

    return run_comparison(methods, launcher, session, bags,
                          args.in_turn or args.domain_id is not None,
                          lambda m: f'== {m}: {files.scenario.name}, {duration:g} s ==',
                          args.prog, stop)


def _report(failure: Failure, log_dir: Path, later: Sequence[Failure]) -> None:
    from rgiwm_launch.runner import tail
    print(f'{PROG}: {failure.line}', file=sys.stderr, flush=True)
    if failure.process and failure.code != EXIT_BAD_INPUT:   # a refusal is its own one line
        for line in tail(log_dir / f'{failure.process}.log'):
            print(f'{PROG}:   | {line}', file=sys.stderr)
    for f in later:
        print(f'{PROG}: also: {f.line}', file=sys.stderr)


def _can_config(args, run, period_s: float):
    """Write the run's bridge (and fake car) parameter files; the CanConfig of the run."""
    import math

    from rgiwm_launch.checks import check_can_bus
    from rgiwm_launch.graph import CanConfig
    lab = args.command == 'lab'
    wait = 0.0
    if not lab:   # a bad value is bad input in a dry run too (before the bus's note)
        try:
            wait = float(args.encoder_wait)
        except ValueError:
            wait = math.nan
        if not (math.isfinite(wait) and 0 < wait <= 60):
            raise ArgumentError(f'--encoder-wait: must be a number of seconds with 0 < S <= 60, '
                                f'got {args.encoder_wait!r}')
    try:
        check_can_bus(args.interface, args.channel, lab)
    except Exception as err:  # CheckError
        if not args.dry_run:
            raise
        print(f'{PROG}: dry run: a real run would refuse: {err}', file=sys.stderr)
    log_dir = args.log_dir.resolve()
    log_dir.mkdir(parents=True, exist_ok=True)
    mode = getattr(args, 'mode', 'realtime')
    bridge, car = _can_files(log_dir, args.bridge_params, args.car_params if lab else None,
                             args.interface, args.channel, mode, lab, period_s, wait,
                             run.controller_file)
    return CanConfig(bridge_params=bridge, car_params=car, mode=mode, interface=args.interface,
                     channel=args.channel)


def _can_files(out_dir: Path, bridge_template: Path, car_template: Path | None, interface: str,
               channel: str, mode: str, lab: bool, period_s: float, wait_s: float,
               controller_file: Path) -> tuple[Path, Path | None]:
    """Write the run's bridge (and, with ``car_template``, fake car) parameter files into
    ``out_dir`` and read them back through their own validating readers, with the torque
    limits against each other: a bad value is an ArgumentError of one line naming the file
    and the field. Returns the paths written."""
    import yaml
    from rgiwm_launch.graph import bridge_params_text, fake_car_params_text

    def template(path: Path, section: str) -> dict:
        if not path.is_file():
            raise ArgumentError(f'no such file: {path}')
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        if not isinstance(doc, dict) or section not in doc:
            raise ArgumentError(f'{path}: no section {section!r}')
        return doc

    bridge = out_dir / 'can_bridge.yaml'
    bridge.write_text(yaml.safe_dump(bridge_params_text(
        template(bridge_template, 'can_bridge'), interface, channel, mode, lab,
        period_s, wait_s), sort_keys=False), encoding='utf-8')
    car = None
    if car_template is not None:
        car = out_dir / 'fake_car.yaml'
        car.write_text(yaml.safe_dump(fake_car_params_text(
            template(car_template, 'fake_car'), interface, channel, period_s),
            sort_keys=False), encoding='utf-8')
    # Both files through their own validating readers now: a bad one is one line, exit 2.
    from rgiwm_can_bridge.params import load_bridge_params, load_fake_car_params
    from rgiwm_common import ParameterError
    from rgiwm_control.design import load_controller_params
    from rgiwm_launch.checks import check_torque_limits
    try:
        bridge_p = load_bridge_params(bridge)
        car_p = load_fake_car_params(car) if car is not None else None
        controller_p = load_controller_params(controller_file)
    except ParameterError as err:
        raise ArgumentError(_template_named(str(err), {bridge: bridge_template,
                                                       car: car_template})) from None
    check_torque_limits(controller_file, controller_p.motor_torque_limit_nm,
                        bridge_template, bridge_p.safety.max_abs_torque_nm,
                        car_template if car is not None else None,
                        car_p.inverter_max_abs_torque_nm if car_p is not None else None)
    return bridge, car


def _template_named(line: str, written: dict) -> str:
    """``line`` with a composed file's path replaced by the file the user wrote (the value
    that is wrong is in it: the launcher sets only the bus and the time source)."""
    for path, source in written.items():
        if path is not None and source is not None and line.startswith(f'{path}: '):
            return f'{source}: {line[len(str(path)) + 2:]}'
    return line


def _sim(args) -> int:
    from rgiwm_launch import domain
    from rgiwm_launch.graph import BACKENDS, RunConfig
    from rgiwm_launch.launchsteps import dry_run_lines, read_run_yaml, stop_on_signals

    parse_methods(args.method, '--method')
    files, check_run_files = _files(args)
    if len(parse_methods(args.method, '--method')) != 1:
        raise ArgumentError(f'--method: one method per run, got {args.method!r}')
    check_run_files(files, args.method)
    duration = _duration(args, files)
    if args.domain_id is not None:
        parse_domain_id(args.domain_id)
    bag = args.bag.resolve()
    if bag.exists():
        raise ArgumentError(f'--bag: {bag} exists already; give a new directory')
    if not args.ready_timeout > 0:
        raise ArgumentError(f'--ready-timeout: must be > 0 s, got {args.ready_timeout!r}')
    run = RunConfig(method=args.method, scenario_file=files.scenario_file,
                    plant_file=files.plant_file, controller_file=files.controller_file,
                    duration_s=duration, scenario_name=files.scenario.name,
                    wheels=tuple(files.plant.wheel_names), bag=bag)
    if args.command == 'sim':
        graph = BACKENDS['sim'](run, executable)
    else:
        graph = BACKENDS[args.command](run, executable,
                                       _can_config(args, run, files.plant.control_period_s))
    log_dir = args.log_dir.resolve()
    if args.dry_run:
        print('\n'.join(dry_run_lines(graph)))
        return EXIT_OK

    lease = (domain.claim(parse_domain_id(args.domain_id)) if args.domain_id is not None
             else domain.allocate())
    prefix = f'[{args.method}] ' if args.prefix is None else args.prefix
    how = 'given' if args.domain_id is not None else f'allocated from {domain.FIRST}..{domain.LAST}'
    print(f'{prefix}[launch] ROS domain {lease.domain_id} ({how}); logs in {log_dir}',
          file=sys.stderr, flush=True)
    if lease.held_by:
        print(f'{prefix}[launch] warning: ROS domain {lease.domain_id} is also in use by '
              f'another run (pid {lease.held_by}); the foreign-publisher check will stop one '
              f'of them', file=sys.stderr, flush=True)

    stop = threading.Event()
    stop_on_signals(stop, prefix)
    env = dict(os.environ, ROS_DOMAIN_ID=str(lease.domain_id))
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)

    from rgiwm_launch.runner import Runner
    from rgiwm_launch.watcher import RclpyGraphView
    view = RclpyGraphView(lease.domain_id)
    record = None
    try:
        on_started = None
        if args.command in ('lab', 'car'):
            record, on_started = _record_run(args, bag.name, lease.domain_id, prefix)
            _emergency_stop_state(view, bag.name, prefix)
        from rgiwm_launch.priority import DEFAULT_PRIORITY
        priority = getattr(args, 'priority', None) or DEFAULT_PRIORITY
        runner = Runner(graph, log_dir, env, view, lease.domain_id, stop_event=stop,
                        prefix=prefix, ready_timeout_s=args.ready_timeout, priority=priority,
                        on_started=on_started)
        failure = runner.run()
    finally:
        if record is not None:
            from rgiwm_common.liveruns import remove_record
            remove_record(record)
        view.close()
        lease.release()
        cleaned = clean_fastdds_shm()
        if cleaned:
            print(f'{prefix}[launch] Fast DDS shared memory: {cleaned} segment(s) of ended or '
                  'killed participants removed (fastdds shm clean)', file=sys.stderr, flush=True)
    if failure is None:
        info = read_run_yaml(bag)
        # one message per step and topic only in virtual time (sim, lab --mode lockstep); in
        # real time (lab --mode realtime, the car) the report's CAN section compares the bag
        # with what the bridge published and the car sent (rgiwm_bags.cansummary)
        lockstep = args.command == 'sim' or getattr(args, 'mode', 'realtime') == 'lockstep'
        problem = bag_problem(info, list(ENCODERS.names(run.wheels)),
                              lockstep_counts(run) if lockstep else None)
        if problem:
            failure = Failure(EXIT_PROCESS_FAILED,
                              f'recorder: the bag {bag} is incomplete: {problem}; log: '
                              f'{log_dir / "recorder.log"}', 'recorder')
        elif args.command in ('lab', 'car'):
            failure = _emergency_stop_failure(bag)
    if failure is not None:
        _report(failure, log_dir, runner.later)
        return failure.code
    return EXIT_OK


def _record_run(args, name: str, domain_id: int, prefix: str):
    """The run's record for ``estop`` (rgiwm_common.liveruns), rewritten with the PIDs as the
    processes start; (its path, the runner's on_started callback). A run directory that cannot
    be used is a warning: the run goes on, ``estop`` then does not find it."""
    from rgiwm_common.liveruns import RunDirError, write_record
    method = args.method

    def write(processes=()):
        return write_record(name, domain_id, args.command, method, tuple(processes))
    try:
        path = write()
    except (RunDirError, OSError) as err:
        print(f'{prefix}[launch] warning: this run is not recorded for estop ({err}); stop it '
              f'with: estop --here, in its network namespace, ROS_DOMAIN_ID={domain_id}',
              file=sys.stderr, flush=True)
        return None, None
    print(f'{prefix}[launch] emergency stop, from any shell of this user: estop (this run '
          f'only: estop --run {name}; reset: estop --reset)', file=sys.stderr, flush=True)

    def update(processes) -> None:       # the PIDs as they start; a failure costs only those
        try:
            write(processes)
        except (RunDirError, OSError):
            pass
    return path, update


def _emergency_stop_state(view, name: str, prefix: str) -> None:
    """The bridge's start state (docs/can.md, "Emergency stop"): no stop persisted -> the
    latched "no stop pending" (data=false); a persisted stop (or a state file that cannot be
    trusted) -> nothing is announced, the bridge holds zero torque until a reset, one line."""
    from rgiwm_can_bridge.estopstate import StopStateFile
    persisted = StopStateFile().read()
    if persisted.engaged:
        print(f'{prefix}[launch] EMERGENCY STOP {persisted.detail}: no torque in this run until '
              f'the reset: estop --reset --run {name} (the run is reported as one with the '
              f'emergency stop engaged, exit code {EXIT_EMERGENCY_STOP})', file=sys.stderr,
              flush=True)
        return
    view.announce_no_stop()


def _emergency_stop_failure(bag: Path) -> Failure | None:
    """A complete lab or car bag whose bridge had the emergency stop engaged: exit 10."""
    from rgiwm_bags.estopdata import load_estop
    try:
        record = load_estop(bag)
    except Exception as err:  # noqa: BLE001 - rosbags raises several unrelated types
        return Failure(EXIT_PROCESS_FAILED, f'recorder: the bag {bag} cannot be read for the '
                       f'emergency stop: {err}', 'recorder')
    if not record.seen:
        return Failure(EXIT_PROCESS_FAILED, f'recorder: the bag {bag} has no emergency-stop '
                       'status of the bridge (/can_bridge/diagnostics)', 'recorder')
    if record.engaged:
        return Failure(EXIT_EMERGENCY_STOP, f'EMERGENCY STOP during the run: '
                       f'{record.describe()}; the bag is complete: {bag}')
    return None


def parse_shm_clean(text: str) -> int:
    """The zombie segments and ports ``fastdds shm clean`` says it removed."""
    import re
    return sum(int(n) for n in re.findall(r'^(\d+) zombie (?:segments|ports) cleaned', text,
                                          re.M))


def clean_fastdds_shm(timeout_s: float = 30.0) -> int:
    """Fast DDS's own ``fastdds shm clean`` after a graph stopped: a participant that did not
    close (SIGKILLed by a fault test or by the launcher after its stop timeout) leaves its
    shared-memory segment and port in /dev/shm (193 segments, 104 MB, after a day of test
    runs here). The tool removes only what no live participant holds (its lock), so a graph
    still running elsewhere keeps its own. Returns how many were removed (0 when the tool is
    missing or fails: nothing else depends on it)."""
    import shutil
    import subprocess
    tool = shutil.which('fastdds')
    if tool is None:
        return 0
    try:
        done = subprocess.run([tool, 'shm', 'clean'], capture_output=True, text=True,
                              timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return 0
    return parse_shm_clean(done.stdout + done.stderr) if done.returncode == 0 else 0


def lockstep_counts(run) -> dict[str, int]:
    """Samples a complete lockstep run of ``run`` has on each per-step topic of the simulator
    (steps 0 .. duration/T: one encoder message and one ground-truth sample per wheel and step;
    the ground truth's batches are counted by their samples, rgiwm_launch.policy.bag_problem).
    """
    period_s = load_plant_params(run.plant_file).control_period_s
    n = int(round(run.duration_s / period_s)) + 1
    return {name: n for w in run.wheels for name in (ENCODERS.name(w), GROUND_TRUTH.name(w))}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (rgiwm_launch.policy)."""
    from rgiwm_launch.checks import CheckError
    args = _parser().parse_args(argv)
    try:
        if args.command == 'check':
            return _check(args)
        if args.command == 'compare':
            return _compare(args)
        return _sim(args)
    except (ArgumentError, CheckError) as err:
        print(f'{PROG}: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == '__main__':
    sys.exit(main())
