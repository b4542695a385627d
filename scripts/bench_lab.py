#!/usr/bin/env python3
"""Benchmark of the CAN path in real time: lab.sh --realtime, the figures.

    python3 scripts/bench_lab.py [--duration 10] [--method proposed] [--runs 1] [--profile]

Runs ``scripts/lab.sh --realtime --duration S --methods M`` (which makes its own private
network namespace; nothing here starts a node itself) ``--runs`` times and prints, per run, the
acceptance figures read from the bags' last diagnostics (rgiwm_bags.cansummary): watchdog trips
(TIMEOUT + NO_ENCODER), LATE and UNANSWERED answers, the loop age p50/p99/max per wheel (encoder
frame received at the bridge -> its answer back at the bridge, the bridge's monotonic clock),
the fake car's missed deadlines, the CPU seconds each process used during the run (the
launcher's ``CPU s since the run was on`` line: /proc/<pid>/stat utime + stime, every thread,
from "the run is on" (every controller armed) to the stop, the driver as last seen <= 0.5 s
before its end; start-up excluded; ``--runs`` > 1 adds the
mean), plus the machine: cores and the load average before and after (the figures mean little
on a loaded machine: run it on an idle one). ``--priority none|fifo`` goes to lab.sh (the
launcher's real-time priorities, docs/architecture.md); ``RGIWM_RECORDER_EXECUTOR`` in the
environment chooses the recorder's loop (docs/bags.md) for a before/after. Acceptance (printed as
PASS/FAIL): 0 watchdog trips within the sample stream (the report's count: the trip
after the last sample is the stream's end), 0 LATE, loop age p99 <= 5 ms, and the report's
verdict held (which also counts missed deadlines and samples lost). ``--profile`` also writes
cProfile statistics of the bridge (main and receive thread) and the fake car (RGIWM_PROFILE_DIR) and
prints their top entries. Exit code 0 when every run passed, 1 otherwise, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
P99_MAX_MS = 5.0


def _loadavg() -> str:
    try:
        return ' '.join(Path('/proc/loadavg').read_text().split()[:3])
    except OSError:
        return '?'


def _figures(report: str) -> dict:
    """The acceptance figures from a lab report's CAN section."""
    out: dict = {'wheels': {}}
    for m in re.finditer(r'^  (rear_\w+): .*watchdog trips (\d+) (.*?)LATE (\d+), UNANSWERED '
                         r'(\d+).*loop age p50/p99/max ([0-9.]+)/([0-9.]+)/([0-9.]+) ms', report,
                         re.M):
        # the report's own count: a last NO_ENCODER trip after the last sample is the end of
        # the stream (the fake car stops first), not the loop's (docs/can.md)
        end = re.search(r'(\d+) of them at the end of the sample stream', m[3])
        out['wheels'][m[1]] = {'trips': int(m[2]) - (int(end[1]) if end else 0),
                               'late': int(m[4]), 'unanswered': int(m[5]),
                               'p50_ms': float(m[6]), 'p99_ms': float(m[7]),
                               'max_ms': float(m[8])}
    m = re.search(r'fake car: (\d+) steps.*?(\d+) of \d+ deadlines missed \(([0-9.]+) %\)', report)
    if m:
        out['steps'], out['misses'], out['miss_pct'] = int(m[1]), int(m[2]), float(m[3])
    m = re.search(r'verdict: (.*)', report)
    out['verdict'] = m[1] if m else '?'
    return out


def _cpu_table(stderr: str) -> dict[str, float]:
    """process -> CPU s from the launcher's 'CPU s since the run was on: name 1.23, ...'
    line (start-up excluded; the driver as last seen <= 0.5 s before its end)."""
    m = re.search(r'\[launch\] CPU s since the run was on: (.*)', stderr)
    out: dict[str, float] = {}
    for item in (m[1].split(', ') if m else []):
        name, _, value = item.rpartition(' ')
        try:
            out[name] = float(value)
        except ValueError:
            pass
    return out


def _profile_top(prof_dir: Path, n: int = 12) -> None:
    import pstats  # noqa: PLC0415 - only with --profile
    for f in sorted(prof_dir.glob('*.prof')):
        print(f'--- cProfile {f.name} (top {n} by own time)')
        pstats.Stats(str(f), stream=sys.stdout).sort_stats('tottime').print_stats(n)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='bench_lab', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', default='10')
    ap.add_argument('--method', default='proposed', choices=('proposed', 'conventional'))
    ap.add_argument('--runs', type=int, default=1)
    ap.add_argument('--profile', action='store_true')
    ap.add_argument('--priority', choices=('none', 'fifo'), default=None,
                    help="lab.sh --priority (default: lab.sh's, none)")
    args = ap.parse_args(argv)
    if not 1 <= args.runs <= 20:
        print(f'bench_lab: --runs: must be 1..20, got {args.runs}', file=sys.stderr)
        return 2
    ok_all = True
    passed = 0
    print(f'bench_lab: {os.cpu_count()} cores, load average {_loadavg()} before; lab.sh '
          f'--realtime --duration {args.duration} --methods {args.method}'
          f'{" --priority " + args.priority if args.priority else ""}, {args.runs} run(s); '
          f'recorder loop {os.environ.get("RGIWM_RECORDER_EXECUTOR", "(default)")}')
    cpu_runs: list[dict[str, float]] = []
    for i in range(args.runs):
        with tempfile.TemporaryDirectory(prefix='bench_lab_') as tmp:
            env = dict(os.environ)
            prof = Path(tmp) / 'prof'
            if args.profile:
                prof.mkdir()
                env['RGIWM_PROFILE_DIR'] = str(prof)
            done = subprocess.run(['bash', str(ROOT / 'scripts' / 'lab.sh'), '--realtime',
                                   '--duration', args.duration, '--methods', args.method,
                                   '--bags-dir', tmp,
                                   *(['--priority', args.priority] if args.priority else [])],
                                  cwd=ROOT, capture_output=True, text=True,
                                  env=env)
            reports = list(Path(tmp).glob('*/report.txt'))
            if not reports:
                print(f'run {i + 1}: lab.sh exit {done.returncode}, no report:\n'
                      + done.stderr[-3000:])
                ok_all = False
                continue
            fig = _figures(reports[0].read_text())
            ok = bool(fig['wheels']) and all(
                w['trips'] == 0 and w['late'] == 0 and w['p99_ms'] <= P99_MAX_MS
                for w in fig['wheels'].values()) and fig['verdict'].startswith('the loop held')
            ok_all &= ok
            passed += ok
            print(f'run {i + 1}: {"PASS" if ok else "FAIL"} (lab.sh exit {done.returncode}); '
                  f'load average after {_loadavg()}')
            for wheel, w in fig['wheels'].items():
                print(f'  {wheel}: watchdog trips within the stream {w["trips"]}, '
                      f'LATE {w["late"]}, UNANSWERED {w["unanswered"]}, loop age p50/p99/max '
                      f'{w["p50_ms"]:.2f}/{w["p99_ms"]:.2f}/{w["max_ms"]:.2f} ms')
            if 'steps' in fig:
                print(f'  fake car: {fig["misses"]} of {fig["steps"]} deadlines missed '
                      f'({fig["miss_pct"]:.1f} %)')
            print(f'  verdict: {fig["verdict"]}')
            cpu = _cpu_table(done.stderr)
            if cpu:
                cpu_runs.append(cpu)
                print(f'  CPU s while the run was on ({args.duration} s): '
                      + ', '.join(f'{k} {v:.2f}' for k, v in cpu.items())
                      + f', total {sum(cpu.values()):.2f}')
            for line in re.findall(r'recorder: closed .*us/message.*', done.stderr):
                print(f'  {line}')
            prio = re.findall(r'\[launch\] (priority: .*|real-time priority.*)', done.stderr)
            for line in prio:
                print(f'  {line}')
            if args.profile:
                _profile_top(prof)
    if len(cpu_runs) > 1:
        names = list(dict.fromkeys(k for c in cpu_runs for k in c))
        print(f'CPU s per run, mean of {len(cpu_runs)}:')
        for name in names:
            vals = [c[name] for c in cpu_runs if name in c]
            each = ', '.join(f'{v:.2f}' for v in vals)
            print(f'  {name:<22} {sum(vals) / len(vals):6.2f}  ({each})')
    print(f'bench_lab: {passed} of {args.runs} run(s) passed; load average {_loadavg()} at the end')
    return 0 if ok_all else 1


if __name__ == '__main__':
    sys.exit(main())
