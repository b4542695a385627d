#!/usr/bin/env python3
"""Faults through the lab path: the time from each fault to zero torque on the CAN bus.

    scripts/bench_faults.py [--repeat 5] [--faults F ...] [--period-s 0.002]
                            [--command-timeout-s 0.1] [--command-max-age-s 0.1]
                            [--encoder-timeout-s 0.05] [--inverter-timeout-s 0.05]
                            [--plant standin|sim] [--json FILE] [--logs DIR] [--no-setup]

Runs the scenarios of ros_ws/src/rgiwm_lab/test/fault_scenarios.py (the same code as
test_faults_process.py: fake car + CAN bridge + a controller as processes over udp_multicast)
--repeat times each, and prints per fault the time from the fault to zero torque on the bus
(ms, from the bus's own receive timestamps; both wheels of every repetition pooled): p50 and
max, with the load average before and after. Faults (see fault_scenarios.py for the moment
each is measured from): controller_kill, bridge_kill (zero = the inverter's own watchdog),
corrupt, replay, silence (the bus going away), estop.

A repetition in which a wheel already held zero torque for another reason when the fault came
(a transient of the loaded machine: the bridge did not count the fault's own trip) is left out
of the figures and counted (``preempted``); a repetition that breaks a rule is counted
``failed`` and its error printed. Exit 0 when no repetition failed.

Inside a private network namespace (lo only; entered by itself, like bench_realtime.py).
Sets itself up first (scripts/setup.sh; --no-setup skips it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_DIR = ROOT / 'ros_ws' / 'src' / 'rgiwm_lab' / 'test'
FAULTS = ('controller_kill', 'bridge_kill', 'corrupt', 'replay', 'silence', 'estop')
PLANTS = {'standin': 'standin_plant:make_plant', 'sim': 'rgiwm_lab.fake_car:table3_plant'}


def _bounded(name: str, lo: float, hi: float):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f'must be in {lo:g}..{hi:g}, got {text}')
        return value
    parse.__name__ = name
    return parse


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):          # one line, exit 2
        self.exit(2, f'bench_faults: error: {message}\n')


def parse_args(argv: list[str]) -> argparse.Namespace:
    ap = _Parser(prog='bench_faults', description=__doc__.split('\n')[0])
    ap.add_argument('--repeat', type=lambda t: int(_bounded('repeat', 1, 100)(t)), default=5,
                    help='repetitions per fault (1..100, default 5)')
    ap.add_argument('--faults', nargs='+', choices=FAULTS, default=list(FAULTS),
                    metavar='FAULT', help=f'which ({", ".join(FAULTS)}); default all')
    ap.add_argument('--period-s', type=_bounded('period', 0.0005, 0.1), default=0.002,
                    help='fake car period (s; default 0.002, as the process tests)')
    ap.add_argument('--command-timeout-s', type=_bounded('timeout', 0.001, 0.1), default=0.1)
    ap.add_argument('--command-max-age-s', type=_bounded('age', 0.001, 0.1), default=0.1)
    ap.add_argument('--encoder-timeout-s', type=_bounded('timeout', 0.001, 0.1), default=0.05)
    ap.add_argument('--inverter-timeout-s', type=_bounded('timeout', 0.001, 0.1), default=0.05)
    ap.add_argument('--plant', choices=tuple(PLANTS), default='standin',
                    help='the fake car plant: the kinematic stand-in (default) or the '
                         "simulator's Table III plant")
    ap.add_argument('--json', type=Path, default=None, help='also write the results as JSON')
    ap.add_argument('--logs', type=Path, default=None, help='work directory (default /tmp/...)')
    ap.add_argument('--no-setup', action='store_true', help='skip scripts/setup.sh')
    return ap.parse_args(argv)


def _load() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def _percentile(values: list[float], q: float) -> float:
    v = sorted(values)
    if not v:
        return math.nan
    k = (len(v) - 1) * q / 100
    lo, hi = math.floor(k), math.ceil(k)
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


def run(args: argparse.Namespace) -> tuple[dict, int]:
    sys.path.insert(0, str(TEST_DIR))
    import fault_scenarios as fs

    params = fs.LabParams(period_s=args.period_s, command_timeout_s=args.command_timeout_s,
                          command_max_age_s=args.command_max_age_s,
                          encoder_timeout_s=args.encoder_timeout_s,
                          inverter_timeout_s=args.inverter_timeout_s, plant=PLANTS[args.plant])
    logdir = args.logs or Path(f'/tmp/rgiwm_bench_faults_{time.strftime("%Y%m%d-%H%M%S")}')
    results: dict = {'params': vars(params), 'load_before': _load(), 'faults': {}}
    failed = 0
    for fault in args.faults:
        entry = {'delays_ms': [], 'preempted': 0, 'failed': 0, 'enabled_after_onset_max': 0,
                 'errors': []}
        for i in range(args.repeat):
            print(f'bench_faults: {fault} {i + 1}/{args.repeat} (load {_load()}) ...',
                  file=sys.stderr, flush=True)
            try:
                res = fs.SCENARIOS[fault](logdir / f'{fault}_{i}', params)
            except Exception as err:   # noqa: BLE001 - counted and printed, the bench goes on
                entry['failed'] += 1
                failed += 1
                entry['errors'].append(f'{type(err).__name__}: {str(err)[:300]}')
                traceback.print_exc(limit=3, file=sys.stderr)
                continue
            for wheel in res.wheels.values():
                if not wheel.own_trip:
                    entry['preempted'] += 1
                    continue
                entry['delays_ms'].append(wheel.delay_ms)
                entry['enabled_after_onset_max'] = max(entry['enabled_after_onset_max'],
                                                       wheel.enabled_after_onset_n)
        results['faults'][fault] = entry
    results['load_after'] = _load()
    return results, failed


def table(results: dict) -> str:
    p = results['params']
    what = {
        'controller_kill': 'controller SIGKILL -> bridge zero frame (TIMEOUT)',
        'bridge_kill': "bridge SIGKILL -> inverter status FAULT, 0 N m (inverter's watchdog)",
        'corrupt': 'corrupt encoder frames (CRC) -> bridge zero frame (NO_ENCODER)',
        'replay': 'replayed encoder frames (alive counter) -> zero frame (NO_ENCODER)',
        'silence': 'bus goes away (no car frames) -> bridge zero frame (NO_ENCODER)',
        'estop': '/emergency_stop published -> bridge zero frames (both wheels)',
    }
    lines = [f"period {p['period_s'] * 1e3:g} ms, command_timeout_s {p['command_timeout_s']:g}, "
             f"command_max_age_s {p['command_max_age_s']:g}, encoder_timeout_s "
             f"{p['encoder_timeout_s']:g}, inverter_timeout_s {p['inverter_timeout_s']:g}, "
             f"plant {p['plant']}",
             '',
             '| fault | fault -> zero torque on the bus | n | p50 ms | max ms | enabled frames '
             'after the fault, max | preempted | failed |',
             '|---|---|---|---|---|---|---|---|']
    for fault, e in results['faults'].items():
        d = e['delays_ms']
        lines.append(f"| `{fault}` | {what[fault]} | {len(d)} | {_percentile(d, 50):.1f} | "
                     f"{max(d) if d else math.nan:.1f} | {e['enabled_after_onset_max']} | "
                     f"{e['preempted']} | {e['failed']} |")
    lines.append('')
    lines.append(f"load average (1, 5, 15 min) before {results['load_before']}, after "
                 f"{results['load_after']} ({os.cpu_count()} CPUs)")
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if not os.environ.get('RGIWM_IN_NETNS'):      # scripts/netns.sh: loopback only, env.sh
        if not args.no_setup:
            subprocess.run(['bash', str(ROOT / 'scripts/setup.sh')], check=True,
                           stdout=sys.stderr)
        return subprocess.call(['bash', str(ROOT / 'scripts/netns.sh'), 'python', __file__,
                                *argv, '--no-setup'])
    results, failed = run(args)
    print(table(results))
    for fault, e in results['faults'].items():
        for err in e['errors']:
            print(f'{fault}: FAILED: {err}')
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
