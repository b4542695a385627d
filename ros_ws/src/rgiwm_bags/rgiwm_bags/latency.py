"""Control-loop latency on the topics: encoder message in, motor-torque command out (figure 3).

The statistics core of the latency probe (the node is :mod:`rgiwm_bags.latency_probe`). The probe
watches only the topic contract of docs/topics.md, so it measures the simulator in
real-time mode and the CAN bridge on the car alike, unchanged::

    latency_probe --wheels rear_left rear_right --period-s 0.001 --json latency.json

For each wheel it subscribes to ``<wheel>/encoders`` and ``<wheel>/motor_torque_command`` and
notes, per message, its ``header.stamp`` and the time it was received. The command that answers
an encoder message carries that message's stamp, so the two pair by stamp:

- **latency** = t_command - t_encoder, both receive times at the probe;
- **deadline miss**: an encoder message whose command arrived later than one control period
  after the encoder message, or never;
- **encoder jitter**: |dt - T| over consecutive encoder messages (stamps one period apart), dt
  the difference of their receive times: how regular the hardware side's period looks from
  outside.

Receive times are taken on three clocks (all nanoseconds), reported side by side:

- ``probe``: the probe's steady clock (``time.monotonic_ns``) when its callback runs. The
  definition of the figure; it includes the probe's own scheduling delay, which cancels only
  when both messages wait equally long.
- ``dds``: the middleware's reception time stamp of each sample (rmw ``received_timestamp``,
  system clock, taken by the DDS receive thread): free of the probe's executor delay.
- ``publish``: from the encoder sample's source time stamp (rmw ``source_timestamp``, the
  publisher's system clock when it wrote the sample) to the command's DDS reception time: the
  issue's "encoder message published to command received", on one machine's clock.

This module (:class:`LatencyRecorder`, :func:`wheel_latency`, :func:`stamp_from_cdr`) is plain
numpy with no ROS import; :mod:`rgiwm_bags.latency_probe` is the thin node around it.
Percentiles are numpy's default (linear interpolation between order statistics).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from rgiwm_common.contract import stamp_ns

__all__ = ['CLOCKS', 'Spread', 'WheelLatency', 'LatencyRecorder', 'wheel_latency', 'spread_us',
           'format_report', 'stamp_from_cdr']

#: The receive-time clocks, in the order they are reported (see the module doc).
CLOCKS = ('probe', 'dds', 'publish')


@dataclass(frozen=True)
class Spread:
    """p50, p99 and maximum of a sample [us]; NaN when the sample is empty."""

    p50_us: float
    p99_us: float
    max_us: float


def spread_us(values_ns: np.ndarray) -> Spread:
    """:class:`Spread` of ``values_ns`` [ns], reported in microseconds."""
    v = np.asarray(values_ns, dtype=np.float64)
    if v.size == 0:
        return Spread(math.nan, math.nan, math.nan)
    p50, p99 = np.percentile(v, [50.0, 99.0])
    return Spread(float(p50) * 1e-3, float(p99) * 1e-3, float(v.max()) * 1e-3)


@dataclass(frozen=True)
class WheelLatency:
    """Latency figures of one wheel over its measurement window (see :func:`wheel_latency`)."""

    #: Encoder messages in the window (from the first one answered to the last one received).
    encoders_n: int
    #: Stamps of the first and last encoder message in the window [ns] (-1 without a window).
    window_start_stamp_ns: int
    window_end_stamp_ns: int
    #: Encoder messages in the window whose command arrived.
    answered_n: int
    #: Deadline misses: commands later than one period, plus encoder messages never answered.
    misses_n: int
    #: misses_n / encoders_n [1] (NaN without encoders).
    miss_rate: float
    #: Encoder messages in the window never answered (counted in misses_n too).
    unanswered_n: int
    #: Answered encoder messages whose command came before them on this clock (< 0 latency).
    negative_n: int
    #: Encoder messages before the first answered one (start-up, not judged).
    before_first_answer_n: int
    #: Encoder messages in the warm-up after the first answered one (not judged).
    warmup_n: int
    #: Commands whose stamp matches no encoder message the probe received (e.g. the controller's
    #: last zero-torque command on shutdown, or an encoder message the probe lost).
    unpaired_commands_n: int
    #: Missing stamps in the encoder sequence inside the window (messages the probe never got).
    encoder_gaps_n: int
    #: Latency t_command - t_encoder of the answered encoder messages.
    latency: Spread
    #: |dt - T| of the encoder inter-arrival times (consecutive stamps only).
    encoder_jitter: Spread


def _first_per_stamp(stamps_ns: np.ndarray, times_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique stamps (sorted) and the earliest receive time of each."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    times = np.asarray(times_ns, dtype=np.int64)
    if stamps.shape != times.shape:
        raise ValueError(f'{stamps.size} stamps for {times.size} receive times')
    order = np.lexsort((times, stamps))
    stamps, times = stamps[order], times[order]
    keep = np.ones(stamps.size, dtype=bool)
    keep[1:] = stamps[1:] != stamps[:-1]
    return stamps[keep], times[keep]


def wheel_latency(encoder_stamp_ns: np.ndarray, encoder_receive_ns: np.ndarray,
                  command_stamp_ns: np.ndarray, command_receive_ns: np.ndarray,
                  period_ns: int, warmup_ns: int = 0) -> WheelLatency:
    """Latency figures of one wheel from the probe's notes.

    ``encoder_stamp_ns`` / ``command_stamp_ns``: header stamps [ns]; ``*_receive_ns``: receive
    times of the same messages on one clock [ns]; ``period_ns``: the control period T [ns], which
    is also the deadline. A stamp received twice counts once (its first arrival). The window runs
    from the first encoder message that was answered, plus ``warmup_ns`` of stamps [ns], to the
    last encoder message received: encoder messages before it (controllers not yet listening,
    or warming up) are counted apart (``before_first_answer_n``, ``warmup_n``), not judged.
    Raises ValueError for mismatched array lengths, a period <= 0 or a warm-up < 0.
    """
    if period_ns <= 0:
        raise ValueError(f'period_ns: must be > 0, got {period_ns}')
    if warmup_ns < 0:
        raise ValueError(f'warmup_ns: must be >= 0, got {warmup_ns}')
    enc_s, enc_t = _first_per_stamp(encoder_stamp_ns, encoder_receive_ns)
    cmd_s, cmd_t = _first_per_stamp(command_stamp_ns, command_receive_ns)
    # Pair each encoder stamp with the command of the same stamp.
    pos = np.searchsorted(cmd_s, enc_s)
    pos_ok = np.minimum(pos, max(cmd_s.size - 1, 0))
    answered = (pos < cmd_s.size) & (cmd_s[pos_ok] == enc_s) if cmd_s.size else \
        np.zeros(enc_s.size, dtype=bool)
    unpaired = int(cmd_s.size - np.count_nonzero(np.isin(cmd_s, enc_s)))
    if not answered.any():
        return _no_window(int(enc_s.size), 0, unpaired)
    first = int(np.argmax(answered))
    start = int(np.searchsorted(enc_s, enc_s[first] + warmup_ns))
    if start >= enc_s.size:
        return _no_window(first, int(enc_s.size) - first, unpaired)
    enc_s, enc_t, answered, pos_ok = enc_s[start:], enc_t[start:], answered[start:], pos_ok[start:]
    latency = cmd_t[pos_ok[answered]] - enc_t[answered]
    late = int(np.count_nonzero(latency > period_ns))
    unanswered = int(np.count_nonzero(~answered))
    misses = late + unanswered
    # Stamps in periods (rounded: a bridge's stamps from the car's clock need not be exact
    # multiples of T); one period apart = consecutive, more = messages the probe never got.
    steps = np.rint(np.diff(enc_s) / period_ns).astype(np.int64)
    gaps = int(np.sum(np.maximum(steps - 1, 0)))
    consecutive = steps == 1
    jitter = np.abs(np.diff(enc_t)[consecutive] - period_ns)
    return WheelLatency(
        encoders_n=int(enc_s.size), window_start_stamp_ns=int(enc_s[0]),
        window_end_stamp_ns=int(enc_s[-1]), answered_n=int(answered.sum()), misses_n=misses,
        miss_rate=misses / enc_s.size, unanswered_n=unanswered,
        negative_n=int(np.count_nonzero(latency < 0)), before_first_answer_n=first,
        warmup_n=start - first,
        unpaired_commands_n=unpaired, encoder_gaps_n=gaps,
        latency=spread_us(latency), encoder_jitter=spread_us(jitter))


def _no_window(before_n: int, warmup_n: int, unpaired_n: int) -> WheelLatency:
    """Figures of a wheel with nothing to judge (no encoder message answered after warm-up)."""
    none = spread_us(np.empty(0))
    return WheelLatency(
        encoders_n=0, window_start_stamp_ns=-1, window_end_stamp_ns=-1, answered_n=0,
        misses_n=0, miss_rate=math.nan, unanswered_n=0, negative_n=0,
        before_first_answer_n=before_n, warmup_n=warmup_n, unpaired_commands_n=unpaired_n,
        encoder_gaps_n=0, latency=none, encoder_jitter=none)


@dataclass
class _Notes:
    stamp_ns: list[int] = field(default_factory=list)
    times_ns: dict[str, list[int]] = field(default_factory=lambda: {c: [] for c in CLOCKS})


class LatencyRecorder:
    """The probe's notes: per wheel, each encoder and command message's stamp and receive times.

    Appending is all a callback does (a few list appends); :meth:`report` computes the figures.
    """

    def __init__(self, wheels: Sequence[str], period_ns: int, warmup_ns: int = 0) -> None:
        """``wheels``: wheel names; ``period_ns``: control period and deadline T [ns] (> 0);
        ``warmup_ns``: stamps after the first answered encoder message left out [ns] (>= 0)."""
        if period_ns <= 0:
            raise ValueError(f'period_ns: must be > 0, got {period_ns}')
        if warmup_ns < 0:
            raise ValueError(f'warmup_ns: must be >= 0, got {warmup_ns}')
        self.warmup_ns = int(warmup_ns)
        if not wheels:
            raise ValueError('wheels: at least one wheel')
        self.wheels = tuple(wheels)
        self.period_ns = int(period_ns)
        self._enc = {w: _Notes() for w in self.wheels}
        self._cmd = {w: _Notes() for w in self.wheels}

    def add_encoder(self, wheel: str, stamp_ns: int, probe_ns: int, dds_ns: int,
                    source_ns: int) -> None:
        """An encoder message: its stamp, probe receive time, DDS reception and source time [ns]."""
        n = self._enc[wheel]
        n.stamp_ns.append(stamp_ns)
        n.times_ns['probe'].append(probe_ns)
        n.times_ns['dds'].append(dds_ns)
        n.times_ns['publish'].append(source_ns)

    def add_command(self, wheel: str, stamp_ns: int, probe_ns: int, dds_ns: int) -> None:
        """A command message: its stamp, probe receive time and DDS reception time [ns]."""
        n = self._cmd[wheel]
        n.stamp_ns.append(stamp_ns)
        n.times_ns['probe'].append(probe_ns)
        n.times_ns['dds'].append(dds_ns)
        n.times_ns['publish'].append(dds_ns)   # "publish": encoder source -> command reception

    def encoder_count(self, wheel: str) -> int:
        """Encoder messages noted so far for ``wheel``."""
        return len(self._enc[wheel].stamp_ns)

    def report(self, clock: str = 'probe') -> dict[str, WheelLatency]:
        """Figures per wheel on ``clock`` (one of :data:`CLOCKS`)."""
        if clock not in CLOCKS:
            raise ValueError(f'clock: one of {CLOCKS}, got {clock!r}')
        return {w: wheel_latency(self._enc[w].stamp_ns, self._enc[w].times_ns[clock],
                                 self._cmd[w].stamp_ns, self._cmd[w].times_ns[clock],
                                 self.period_ns, self.warmup_ns) for w in self.wheels}

    def save_npz(self, path: str) -> None:
        """The raw notes as a numpy .npz (``<wheel>_<encoder|command>_<stamp|probe|dds|publish>``,
        int64 ns), for a closer look at a run."""
        arrays = {}
        for kind, notes in (('encoder', self._enc), ('command', self._cmd)):
            for w, n in notes.items():
                arrays[f'{w}_{kind}_stamp'] = np.array(n.stamp_ns, dtype=np.int64)
                for c in CLOCKS:
                    arrays[f'{w}_{kind}_{c}'] = np.array(n.times_ns[c], dtype=np.int64)
        np.savez(path, **arrays)

    def to_dict(self) -> dict:
        """Every clock's figures as plain data (JSON-ready), plus the settings."""
        return _no_nan({'period_ns': self.period_ns, 'warmup_ns': self.warmup_ns,
                        'wheels': list(self.wheels),
                        'clocks': {c: {w: asdict(r) for w, r in self.report(c).items()}
                                   for c in CLOCKS}})


def _no_nan(value):
    """NaN -> None throughout (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_no_nan(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _num(value, fmt: str) -> str:
    """``value`` formatted with ``fmt`` (e.g. '8.0f'), or a right-aligned '-' for None."""
    return format(value, fmt) if value is not None else format('-', '>' + fmt.split('.')[0])


def format_report(data: dict, p99_target_us: float | None = None,
                  miss_target: float | None = None) -> str:
    """A text table of :meth:`LatencyRecorder.to_dict` output (optionally with the targets)."""
    lines = [f'{"clock":8s} {"wheel":11s} {"n":>7s} {"p50 us":>8s} {"p99 us":>8s} '
             f'{"max us":>9s} {"misses":>7s} {"rate %":>7s} {"jit p50":>8s} {"jit p99":>8s} '
             f'{"jit max":>8s}']
    for clock, wheels in data['clocks'].items():
        for w, r in wheels.items():
            lat, jit = r['latency'], r['encoder_jitter']
            rate = None if r['miss_rate'] is None else 100 * r['miss_rate']
            lines.append(f'{clock:8s} {w:11s} {r["encoders_n"]:7d} {_num(lat["p50_us"], "8.0f")} '
                         f'{_num(lat["p99_us"], "8.0f")} {_num(lat["max_us"], "9.0f")} '
                         f'{r["misses_n"]:7d} {_num(rate, "7.3f")} '
                         f'{_num(jit["p50_us"], "8.0f")} {_num(jit["p99_us"], "8.0f")} '
                         f'{_num(jit["max_us"], "8.0f")}')
    if p99_target_us is not None or miss_target is not None:
        lines.append(f'targets: p99 <= {p99_target_us:g} us, misses <= {100 * miss_target:g} %'
                     ' (latency and misses on the probe clock; jitter = |dt - T| of the encoder '
                     'arrivals)')
    return '\n'.join(lines)


# -- reading a serialized message --------------------------------------------------------------

_CDR_LE = b'\x00\x01'
_STAMP = struct.Struct('<iI')


def stamp_from_cdr(data: bytes) -> int:
    """``header.stamp`` [ns] of a serialized message that starts with a std_msgs/Header
    (little-endian CDR, the encapsulation ROS 2 uses on x86): read without deserializing.
    Raises ValueError for another encapsulation or a short buffer."""
    if len(data) < 12 or data[:2] != _CDR_LE:
        raise ValueError(f'not a little-endian CDR message with a header ({data[:4]!r}...)')
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return stamp_ns(sec, nanosec)
