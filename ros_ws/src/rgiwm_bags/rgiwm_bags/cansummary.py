"""The CAN path's figures of a recorded run: the bridge's and the fake car's last diagnostics.

    can_summary BAG [BAG ...]

Reads the last ``/can_bridge/diagnostics`` (the bridge publishes a final one after its last
frame, with the whole run's loop age) and the last ``/fake_car/diagnostics`` (lab only) of each
bag and prints a few lines per run: frames and frame faults, the bridge's safety counters
(watchdog trips TIMEOUT/NO_ENCODER, LATE, UNANSWERED, ...), the loop age p50/p99/max, the fake
car's steps, deadline misses and inverter faults, and a verdict line:

- lockstep: any safety trip is a failure (a healthy lockstep run never trips one);
- real time: the loop held its rate only with 0 watchdog trips, 0 LATE, 0 UNANSWERED, loop age
  p99 <= ``LOOP_AGE_P99_MAX_MS``, at most ``MISSES_MAX_SHARE`` of the fake car's deadlines
  missed and every step's sample published (none stale at the bridge); otherwise
  the line says plainly ``DID NOT HOLD ITS RATE`` and why;
- always: the emergency stop was never engaged (the bridge's ``engaged`` count: a run with
  every wheel held at zero torque for part of it is no valid run, whatever else passed);
- always: every encoder sample the bridge published is in the bag (its ``encoder_samples``
  against the bag's ``run.yaml`` count of ``/<wheel>/encoders``), or the run failed.

Exit code 0, or 9 when a run failed its verdict (lab.sh/car.sh pass it on), 10 when the
failure of a run is that its emergency stop was engaged (the launcher's code), 2 for a bad bag.
No ROS import (rosbags).
"""

from __future__ import annotations

import sys
from pathlib import Path
from collections.abc import Sequence
from typing import Any

import yaml
from rosbags.highlevel import AnyReader

from rgiwm_common.contract import CAN_BRIDGE_DIAGNOSTICS, ENCODERS, FAKE_CAR_DIAGNOSTICS

__all__ = ['read_can_diagnostics', 'can_diagnostics_of', 'summarize', 'check_can_path',
           'written_counts', 'main',
           'LOOP_AGE_P99_MAX_MS', 'MISSES_MAX_SHARE', 'EXIT_NOT_HELD']

LOOP_AGE_P99_MAX_MS = 5.0
MISSES_MAX_SHARE = 0.01
#: samples of a real-time run that may go unpublished: those the fake car sent before the
#: bridge had opened the bus and paired its first frames
SAMPLES_START_MARGIN = 2
EXIT_NOT_HELD = 9
#: a run with the emergency stop engaged (the launcher's code, rgiwm_launch.policy)
EXIT_EMERGENCY_STOP = 10
#: the bridge's safety counters that a healthy run never increments (per wheel)
_TRIPS = ('TIMEOUT', 'NO_ENCODER')
#: (FOREIGN_PUBLISHER: commands refused while another publisher than the armed one was on the
#: wheel's command topic, docs/can.md "Rules in force")
_ANSWER_FAULTS = ('LATE', 'UNANSWERED', 'DUPLICATE', 'NON_FINITE', 'OVER_LIMIT', 'MALFORMED',
                  'FOREIGN_PUBLISHER')
_FRAME_ERRORS = ('ChecksumError', 'DlcError', 'CounterJumpError', 'RepeatedCounterError',
                 'FrameFormatError', 'UnknownFrameError', 'SignalValueError')


def read_can_diagnostics(bag: str | Path) -> dict[str, dict[str, dict[str, str]]]:
    """{'/can_bridge/diagnostics' | '/fake_car/diagnostics': {status name: {key: value}}} of
    the last message of each topic in ``bag`` (missing topics are left out)."""
    out: dict[str, dict[str, dict[str, str]]] = {}
    topics = (CAN_BRIDGE_DIAGNOSTICS.name(), FAKE_CAR_DIAGNOSTICS.name())
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        if not conns:     # (no connections would read every message of the bag)
            return out
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            out[conn.topic] = _statuses({st.name: (st.level, st.message,
                                                   {kv.key: kv.value for kv in st.values})
                                         for st in m.status})
    return out


def can_diagnostics_of(run: Any) -> dict[str, dict[str, dict[str, str]]]:
    """:func:`read_can_diagnostics` of a RunData: from the diagnostics read with the run
    (rgiwm_bags.bagdata), else (a RunData built in memory) from its bag."""
    if getattr(run, 'diagnostics', None) is None:
        return read_can_diagnostics(run.path)
    out: dict[str, dict[str, dict[str, str]]] = {}
    for topic in (CAN_BRIDGE_DIAGNOSTICS.name(), FAKE_CAR_DIAGNOSTICS.name()):
        messages = run.diagnostics.get(topic)
        if messages:
            out[topic] = _statuses({st.name: (st.level, st.message, st.values)
                                    for st in messages[-1]})
    return out


def _statuses(by_name: dict[str, tuple[Any, str, dict[str, str]]]
              ) -> dict[str, dict[str, str]]:
    """{status name: its values with '_level' and '_message'} of (level, message, values)."""
    return {name: values | {'_level': str(int.from_bytes(bytes(level), 'little')
                                          if isinstance(level, (bytes, bytearray))
                                          else int(level)),
                            '_message': message}
            for name, (level, message, values) in by_name.items()}


def _int(values: dict[str, str], key: str) -> int:
    try:
        return int(values.get(key, 0))
    except ValueError:
        return 0


def _float(values: dict[str, str], key: str) -> float | None:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return None


def summarize(label: str, diags: dict[str, dict[str, dict[str, str]]],
              written: dict[str, int] | None = None) -> tuple[list[str], bool]:
    """The lines of one run and whether it passed its verdict. ``written``: messages written
    per topic (the bag's run.yaml); without it the bag's completeness is not checked."""
    lines, ok, _, _ = check_can_path(label, diags, written)
    return lines, ok


def check_can_path(label: str, diags: dict[str, dict[str, dict[str, str]]],
                   written: dict[str, int] | None = None
                   ) -> tuple[list[str], bool, list[str], str]:
    """:func:`summarize`, with the problems found (one short text each) and the mode
    ('lockstep' or 'realtime'; '' without bridge diagnostics). The run passed when no problem
    was found."""
    bridge = diags.get(CAN_BRIDGE_DIAGNOSTICS.name())
    car = diags.get(FAKE_CAR_DIAGNOSTICS.name(), {})
    if not bridge:
        return ([f'CAN path, {label}: no /can_bridge/diagnostics in the bag'], False,
                ['no /can_bridge/diagnostics in the bag'], '')
    loop = car.get('fake_car: loop', {})
    bus = bridge.get('can_bridge: bus', {})
    mode = loop.get('mode') or ('lockstep' if 'lockstep' in bus.get('time_source', '')
                                else 'realtime')
    problems: list[str] = []
    lines = _bus_lines(label, mode, bus, problems)
    worst_p99 = None
    samples: dict[str, tuple[int, int]] = {}
    for name, v in sorted(bridge.items()):
        if not name.startswith('can_bridge: ') or name in ('can_bridge: bus',
                                                            'can_bridge: emergency_stop'):
            continue
        wheel = name[len('can_bridge: '):]
        p99, samples[wheel] = _wheel_lines(wheel, v, mode, written, lines, problems)
        if p99 is not None:
            worst_p99 = p99 if worst_p99 is None else max(worst_p99, p99)
    if loop:
        lines.append(_fake_car_line(car, loop, mode, samples, problems))
    if mode == 'realtime' and (worst_p99 is None or worst_p99 > LOOP_AGE_P99_MAX_MS):
        problems.append('loop age p99 ' + ('unknown' if worst_p99 is None else
                                           f'{worst_p99:.2f} ms') +
                        f' > {LOOP_AGE_P99_MAX_MS:g} ms')
    estop = bridge.get('can_bridge: emergency_stop', {})
    if _int(estop, 'engaged'):
        # every wheel held at zero torque for part of the run: the safety checks did not trip,
        # but the run is no valid run of the controller (rgiwm_bags.estopdata says when)
        n = _int(estop, 'engaged')
        problems.insert(0, f'the EMERGENCY STOP was engaged ({n} time{"s" if n != 1 else ""}'
                           + (', from the start: a persisted stop'
                              if _int(estop, 'engaged_at_start') else '') + ')')
    ok = not problems
    lines.append(_verdict_line(ok, mode, worst_p99, bool(_int(estop, 'engaged')), problems))
    return lines, ok, problems, mode


def _bus_lines(label: str, mode: str, bus: dict[str, str], problems: list[str]) -> list[str]:
    """The run's heading and the bus line; corrupt frames are a problem."""
    errors = {k: _int(bus, k) for k in _FRAME_ERRORS if _int(bus, k)}
    if errors:
        problems.append(f'{sum(errors.values())} corrupt frames')
    return [f'CAN path, {label} ({mode}; {bus.get("time_source", "?")}):',
            f'  bus: {_int(bus, "rx")} frames received, {_int(bus, "accepted")} accepted, '
            f'{sum(errors.values())} dropped'
            + (f' ({", ".join(f"{k} {v}" for k, v in errors.items())})' if errors else '')
            + f', {_int(bus, "lost_frames")} lost; sample clock: '
            f'{_int(bus, "sample_clock_samples")} samples, '
            f'{_int(bus, "sample_clock_skipped")} skipped, '
            f'{_int(bus, "sample_clock_resyncs")} resyncs']


def _wheel_lines(wheel: str, v: dict[str, str], mode: str, written: dict[str, int] | None,
                 lines: list[str], problems: list[str]
                 ) -> tuple[float | None, tuple[int, int]]:
    """A wheel's two lines (commands and safety counters; encoder samples) and its problems;
    returns its loop-age p99 [ms] (None: unknown) and (published, stale) encoder samples."""
    trips = {k: _int(v, f'command_{k}') for k in _TRIPS}
    # A NO_ENCODER trip no sample followed is the end of the stream (the car stopped
    # sending, as it does first in an ordered stop), not a gap in the loop; bags without
    # the counter count every trip.
    at_end = (0 if 'command_NO_ENCODER_resumed' not in v else
              max(0, trips['NO_ENCODER'] - _int(v, 'command_NO_ENCODER_resumed')))
    faults = {k: _int(v, f'command_{k}') for k in _ANSWER_FAULTS}
    p50, p99, mx = (_float(v, f'loop_age_run_{q}_ms') for q in ('p50', 'p99', 'max'))
    age = (f'loop age p50/p99/max {p50:.2f}/{p99:.2f}/{mx:.2f} ms '
           f'({_int(v, "loop_age_run_n")} answers)' if p99 is not None else 'loop age: n/a')
    lines.append(
        f'  {wheel}: {_int(v, "torque_frames")} torque frames, {_int(v, "zero_frames")} '
        f'zero-torque; watchdog trips {sum(trips.values())} '
        f'(TIMEOUT {trips["TIMEOUT"]}, NO_ENCODER {trips["NO_ENCODER"]}'
        + (f', {at_end} of them at the end of the sample stream' if at_end else '') + '); '
        + ', '.join(f'{k} {n}' for k, n in faults.items())
        + f'; latches {_int(v, "command_latches")}, stopped {_int(v, "command_STOPPED")}; '
        + age)
    published = _int(v, 'encoder_samples')
    stale = _int(v, 'encoder_stale')
    in_bag = None if written is None else written.get(ENCODERS.name(wheel), 0)
    lines.append(f'    encoder samples: {published} published, {stale} stale'
                 + ('' if in_bag is None else f', {in_bag} in the bag'))
    if in_bag is not None and in_bag < published:
        problems.append(f'{wheel}: {published - in_bag} '
                        'published encoder samples are not in the bag')
    # lockstep: the safety clock is virtual, so even the stream's end trips nothing
    in_stream = sum(trips.values()) - (at_end if mode == 'realtime' else 0)
    if in_stream + sum(faults.values()):
        parts = [f'{in_stream} watchdog trips'] if in_stream else []
        parts += [f'{n} {k}' for k, n in faults.items() if n]
        problems.append(f'{wheel}: ' + ', '.join(parts))
    return p99, (published, stale)


def _fake_car_line(car: dict[str, dict[str, str]], loop: dict[str, str], mode: str,
                   samples: dict[str, tuple[int, int]], problems: list[str]) -> str:
    """The fake car's line (steps, timing, inverters) and its problems."""
    steps = _int(loop, 'steps')
    inv = _inverter_parts(car, problems)
    if mode == 'lockstep':
        timing = (f'lockstep, {loop.get("timing_wall_s", "?")} s wall, real-time factor '
                  f'{loop.get("timing_real_time_factor", "?")}, answer wait p50/p99/max '
                  f'{loop.get("timing_answer_wait_p50_us", "?")}/'
                  f'{loop.get("timing_answer_wait_p99_us", "?")}/'
                  f'{loop.get("timing_answer_wait_max_us", "?")} us')
    else:
        timing = _realtime_timing(loop, steps, samples, problems)
    return (f'  fake car: {steps} steps, {_int(loop, "tx_frames")} frames sent; '
            f'{timing}; inverters: {"; ".join(inv)}')


def _inverter_parts(car: dict[str, dict[str, str]], problems: list[str]) -> list[str]:
    """One part per fake inverter (state, faults, corrupt frames) and their problems."""
    inv = []
    for name, v in sorted(car.items()):
        if not name.endswith(' inverter'):
            continue
        trips = sum(_int(v, k) for k in v if k.startswith('fault_'))
        inv.append(f'{name[len("fake_car: "):-len(" inverter")]} {v.get("_message", "")}'
                   f' ({trips} faults, {_int(v, "corrupt")} corrupt frames)')
        if trips:
            problems.append(f'inverter {name}: {trips} faults')
        # a torque frame that failed the inverter's checks (CRC, alive counter: a
        # frame lost on the way is a counter jump) is a frame the loop did not deliver
        if _int(v, 'corrupt'):
            problems.append(f'{name[len("fake_car: "):]}: {_int(v, "corrupt")} corrupt '
                            'or lost torque frames')
    return inv


def _realtime_timing(loop: dict[str, str], steps: int, samples: dict[str, tuple[int, int]],
                     problems: list[str]) -> str:
    """A real-time run's timing (deadlines, period) and its problems: deadlines missed,
    samples that never reached the controllers."""
    misses = _int(loop, 'timing_misses')
    timing = (f'{misses} of {steps} deadlines missed '
              f'({100.0 * misses / max(steps, 1):.1f} %), {_int(loop, "timing_resyncs")} '
              f'resyncs, period p50/p99/max {loop.get("timing_period_p50_us", "?")}/'
              f'{loop.get("timing_period_p99_us", "?")}/'
              f'{loop.get("timing_period_max_us", "?")} us')
    if misses > MISSES_MAX_SHARE * max(steps, 1):
        problems.append(f'{misses} deadlines missed ({100.0 * misses / max(steps, 1):.1f}'
                        f' % > {100 * MISSES_MAX_SHARE:g} %)')
    for wheel, (published, stale) in samples.items():
        # the fake car sends step 0 .. steps (steps + 1 samples); the first few may
        # precede the bridge's opening, hence the margin of the start-up
        if published + SAMPLES_START_MARGIN < steps:
            problems.append(f'{wheel}: {steps - published} of {steps} samples never '
                            f'reached the controllers ({stale} stale at the '
                            'bridge)')
    return timing


def _verdict_line(ok: bool, mode: str, worst_p99: float | None, estop_engaged: bool,
                  problems: list[str]) -> str:
    """The run's verdict line."""
    if ok:
        return '  verdict: ' + ('lockstep, no safety check tripped' if mode == 'lockstep'
                                else f'the loop held its rate (0 watchdog trips, 0 LATE, '
                                f'loop age p99 {worst_p99:.2f} ms <= '
                                f'{LOOP_AGE_P99_MAX_MS:g} ms)')
    if mode == 'lockstep':
        return ('  verdict: FAILED: ' + ('' if estop_engaged else
                                         'safety checks tripped in a lockstep run: ')
                + '; '.join(problems))
    return '  verdict: THE LOOP DID NOT HOLD ITS RATE: ' + '; '.join(problems)


def written_counts(run_info: Any) -> dict[str, int] | None:
    """Messages written per topic, from a bag's run.yaml (None without its topics)."""
    topics = (run_info or {}).get('topics')
    if not topics:
        return None
    return {name: int((counts or {}).get('written', 0)) for name, counts in topics.items()}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``can_summary``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or any(a.startswith('-') for a in args):
        print('can_summary: usage: can_summary BAG [BAG ...]', file=sys.stderr)
        return 2
    all_ok = True
    estop = False
    print()
    print('CAN path (docs/can.md)')
    for bag in args:
        path = Path(bag)
        if not (path / 'metadata.yaml').is_file():
            print(f'can_summary: {bag}: not a bag directory', file=sys.stderr)
            return 2
        try:
            diags = read_can_diagnostics(path)
        except Exception as err:  # noqa: BLE001 - rosbags raises several unrelated types
            print(f'can_summary: {bag}: cannot read the bag: {err}', file=sys.stderr)
            return 2
        info: Any = {}
        if (path / 'run.yaml').is_file():
            info = yaml.safe_load((path / 'run.yaml').read_text(encoding='utf-8')) or {}
        label = f'{info.get("method", "?")} ({path.name})'
        lines, ok = summarize(label, diags, written_counts(info))
        all_ok &= ok
        estop |= bool(_int(diags.get(CAN_BRIDGE_DIAGNOSTICS.name(), {}).get(
            'can_bridge: emergency_stop', {}), 'engaged'))
        print('\n'.join(lines))
    return 0 if all_ok else EXIT_EMERGENCY_STOP if estop else EXIT_NOT_HELD


if __name__ == '__main__':
    sys.exit(main())
