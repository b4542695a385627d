"""Torque-reference profiles and scenario files. No ROS import.

A profile is turned into breakpoints (time [s] after the trajectory's start, value [N m]) with
linear interpolation between them and the last value held; that is exactly what the reference
generator publishes as a latched ``trajectory_msgs/JointTrajectory`` and what the controller
samples at each encoder stamp, so generator and controller share one definition.

Profiles (all values in N m, times in s, relative to the scenario start):
- ``ramp``: ``initial_nm`` until ``start_s``, then linear to ``final_nm`` over ``ramp_time_s``,
  then held (ramp-to-saturation: the paper's 64 N m / 10 s and 70 N m / 10 s);
- ``step``: ``initial_nm``, then ``final_nm`` from ``start_s`` on;
- ``trapezoid``: ``initial_nm``, linear to ``final_nm`` over ``ramp_time_s`` from ``start_s``,
  held for ``hold_s``, back to ``initial_nm`` over ``fall_time_s``;
- ``sine``: ``initial_nm + amplitude_nm sin(2 pi frequency_hz (t - start_s))`` from ``start_s``
  for ``duration_s``, sampled every ``sample_period_s`` (default 1 ms).

Limits of a scenario file (checked when it is read, before anything is allocated; each
violation is a ParameterError of one line naming the file and the field):

- ``name``: one path component, ``[A-Za-z0-9][A-Za-z0-9_.-]{0,63}`` without ``..`` (it names the
  bags, so it must not lead out of the bags directory);
- ``duration_s`` and every profile time (``start_s``, ``ramp_time_s``, ``hold_s``,
  ``fall_time_s``, ``duration_s``): finite, > 0 (``start_s``, ``hold_s``: >= 0) and at most
  ``MAX_TIME_S`` (3600 s);
- torques (``initial_nm``, ``final_nm``, ``amplitude_nm``): finite, |x| <= ``MAX_ABS_TORQUE_NM``
  (10 000 N m: a bound on typing errors, far above any motor; the controller limits the output);
- sine: ``sample_period_s`` at least ``duration_s / MAX_POINTS`` (at most ``MAX_POINTS`` =
  100 000 breakpoints, 10 s at 0.1 ms) and ``frequency_hz`` at most ``0.5 / sample_period_s``
  (no aliasing) and at most ``MAX_FREQUENCY_HZ`` (5 kHz, the Nyquist frequency of the shortest
  control period, 0.1 ms: the controller samples the reference once per period);
- ``pre_mesh`` (optional; rgiwm_control.premesh): ``motor_torque_nm`` in [-20, 0) and
  |x| <= ``max_abs_torque_nm`` in (0, 20] N m, ``tolerance_rad`` in [0, 0.01] (and below L_n/2,
  checked by the controller and the launcher), ``debounce_samples`` 1..100, ``hold_s`` in
  [0, 10] s, ``timeout_s`` in (0, 60] s;
- the wheel names under each method are among rgiwm_common.WHEELS (``rear_left``,
  ``rear_right``), methods among rgiwm_control.design.METHODS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Mapping

import numpy as np
from numba import njit

from rgiwm_common import (WHEELS, ParameterError, build_dataclass, flatten, read_ros_parameters,
                          short_repr)
from rgiwm_common.cli import ArgumentParser, check_safe_name, existing_file, run_cli

from rgiwm_control.design import METHODS
from rgiwm_control.premesh import PreMeshConfig, check_pre_mesh

__all__ = ['Profile', 'Scenario', 'Trajectory', 'load_scenario', 'scenario_from_mapping',
           'check_profile', 'PROFILES', 'MAX_POINTS', 'MAX_TIME_S', 'MAX_ABS_TORQUE_NM',
           'MAX_FREQUENCY_HZ']

PROFILES = ('ramp', 'step', 'trapezoid', 'sine')
#: Most breakpoints of one generated trajectory (a sine): 10 s at 0.1 ms.
MAX_POINTS = 100_000
#: Longest time [s] in a scenario (run length, profile times): one hour.
MAX_TIME_S = 3600.0
#: Largest |torque| [N m] a scenario may ask for (catches typing errors, e.g. 6400 for 64.00).
MAX_ABS_TORQUE_NM = 10_000.0
#: Highest sine frequency [Hz]: the Nyquist frequency of the shortest control period (0.1 ms;
#: the controller samples its reference once per period, rgiwm_control.design).
MAX_FREQUENCY_HZ = 5000.0

_TIME = {'max': MAX_TIME_S}
_TORQUE = {'min': -MAX_ABS_TORQUE_NM, 'max': MAX_ABS_TORQUE_NM}


@dataclass(frozen=True)
class Profile:
    """One wheel's reference profile (see the module doc for the shapes)."""

    profile: str = field(default='ramp', metadata={'choices': PROFILES})
    start_s: float = field(default=0.0, metadata={'min': 0.0, **_TIME})
    initial_nm: float = field(default=0.0, metadata=_TORQUE)
    final_nm: float = field(default=0.0, metadata=_TORQUE)
    ramp_time_s: float = field(default=10.0, metadata={'gt': 0.0, **_TIME})
    hold_s: float = field(default=0.0, metadata={'min': 0.0, **_TIME})
    fall_time_s: float = field(default=1.0, metadata={'gt': 0.0, **_TIME})
    amplitude_nm: float = field(default=0.0, metadata=_TORQUE)
    #: (0, MAX_FREQUENCY_HZ]: the controller samples its reference once per control period.
    frequency_hz: float = field(default=1.0, metadata={'gt': 0.0, 'max': MAX_FREQUENCY_HZ})
    duration_s: float = field(default=10.0, metadata={'gt': 0.0, **_TIME})
    sample_period_s: float = field(default=1e-3, metadata={'gt': 0.0, **_TIME})


def check_profile(p: Profile, where: str = '') -> None:
    """Raise ParameterError (naming ``where`` + the field) if ``p`` would generate more than
    MAX_POINTS breakpoints or alias its sine; cheap, and done before any allocation."""
    if p.profile != 'sine':
        return
    points = p.duration_s / p.sample_period_s
    if not points <= MAX_POINTS:
        raise ParameterError(
            f'{where}sample_period_s: must be >= duration_s / {MAX_POINTS} = '
            f'{p.duration_s / MAX_POINTS:g} s (at most {MAX_POINTS} points), got '
            f'{p.sample_period_s:g} s ({points:.3g} points over {p.duration_s:g} s)')
    if not p.frequency_hz <= 0.5 / p.sample_period_s:
        raise ParameterError(
            f'{where}frequency_hz: must be <= 0.5 / sample_period_s = '
            f'{0.5 / p.sample_period_s:g} Hz (Nyquist), got {p.frequency_hz:g} Hz')


class Trajectory:
    """Breakpoints (t_s, value_nm), linear in between, first/last value held outside."""

    def __init__(self, times_s, values_nm):
        times = [float(t) for t in times_s]
        values = [float(v) for v in values_nm]
        if not times or len(times) != len(values):
            raise ValueError('a trajectory needs as many values as times, at least one')
        if any(b < a for a, b in zip(times, times[1:])):
            raise ValueError('trajectory times must not decrease')
        if not all(math.isfinite(x) for x in times + values):
            raise ValueError('trajectory times and values must be finite')
        self.times_s = times
        self.values_nm = values
        self._times = np.array(times, dtype=np.float64)
        self._values = np.array(values, dtype=np.float64)

    @classmethod
    def from_profile(cls, p: Profile) -> Trajectory:
        """The breakpoints of profile ``p``."""
        check_profile(p)
        t0, a, b = p.start_s, p.initial_nm, p.final_nm
        if p.profile == 'ramp':
            return cls([0.0, t0, t0 + p.ramp_time_s], [a, a, b])
        if p.profile == 'step':
            # Two points at the same time: the later one wins from t0 on.
            return cls([0.0, t0, t0], [a, a, b])
        if p.profile == 'trapezoid':
            t1 = t0 + p.ramp_time_s
            t2 = t1 + p.hold_s
            return cls([0.0, t0, t1, t2, t2 + p.fall_time_s], [a, a, b, b, a])
        n = max(1, int(round(p.duration_s / p.sample_period_s)))
        times = [0.0] + [t0 + k * p.sample_period_s for k in range(n + 1)]
        values = [a] + [a + p.amplitude_nm * math.sin(2.0 * math.pi * p.frequency_hz
                                                      * k * p.sample_period_s)
                        for k in range(n + 1)]
        values[-1] = a
        return cls(times, values)

    def __call__(self, t_s: float) -> float:
        """The value [N m] at ``t_s`` seconds after the start (``interpolate``)."""
        return float(interpolate(self._times, self._values, self._times.size, t_s))


@njit(cache=True, inline='always')
def interpolate(times, values, n, t):
    """The one reference interpolation, for Python (Trajectory.__call__) and for the numba
    kernels (rgiwm_batch.closed_loop): the first ``n`` breakpoints ``times`` [s] / ``values``,
    linear in between, the later of two equal times wins, first/last value held outside."""
    i = np.searchsorted(times[:n], t, side='right')
    if i == 0:
        return values[0]
    if i == n:
        return values[n - 1]
    ta = times[i - 1]
    tb = times[i]
    if tb == ta:
        return values[i]
    w = (t - ta) / (tb - ta)
    return values[i - 1] + w * (values[i] - values[i - 1])


@dataclass(frozen=True)
class Scenario:
    """A named run: its duration and, per method and wheel, the reference profile."""

    name: str
    duration_s: float
    #: profiles[method][wheel]: joint torque for "proposed", motor torque for "conventional".
    profiles: Mapping[str, Mapping[str, Profile]]
    #: The pre-meshing start (rgiwm_control.premesh), both methods; disabled when the file has
    #: no ``pre_mesh`` namespace. With it enabled the profiles' t = 0 is the end of its hold.
    pre_mesh: PreMeshConfig = PreMeshConfig()

    def trajectory(self, method: str, wheel: str) -> Trajectory:
        """The reference trajectory of ``wheel`` for ``method``."""
        try:
            return Trajectory.from_profile(self.profiles[method][wheel])
        except KeyError as err:
            raise ParameterError(f'scenario {self.name!r} has no profile for method {method!r}, '
                                 f'wheel {wheel!r}') from err


def scenario_from_mapping(values: Mapping[str, Any], where: str = '') -> Scenario:
    """Build a Scenario from the ``scenario`` namespace of a parameter file."""
    values = dict(values)
    name = values.pop('name', None)
    if not isinstance(name, str) or not name:
        raise ParameterError(f'{where}name: a scenario needs a name (a string)')
    check_safe_name(name, f'{where}name')
    duration = values.pop('duration_s', None)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) \
            or not 0 < duration <= MAX_TIME_S:
        raise ParameterError(f'{where}duration_s: must be a number in (0, {MAX_TIME_S:g}] s, '
                             f'got {short_repr(duration)}')
    pre_mesh = _pre_mesh_from(values.pop('pre_mesh', None), where)
    profiles: dict[str, dict[str, Profile]] = {}
    for method, wheels in values.items():
        if method not in METHODS:
            raise ParameterError(f'{where}{short_repr(method)}: unknown key (expected name, '
                                 f'duration_s, pre_mesh, {", ".join(METHODS)})')
        if not isinstance(wheels, dict) or not wheels:
            raise ParameterError(f'{where}{method}: expected a mapping of wheel names to profiles')
        profiles[method] = {}
        for wheel, prof in wheels.items():
            if wheel not in WHEELS:
                shown = wheel if isinstance(wheel, str) else short_repr(wheel)
                raise ParameterError(f'{where}{method}.{shown[:64]}: unknown wheel '
                                     f'(known: {", ".join(WHEELS)})')
            if not isinstance(prof, dict):
                raise ParameterError(f'{where}{method}.{wheel}: expected a profile mapping')
            profile = build_dataclass(Profile, flatten(prof), where=f'{where}{method}.{wheel}.')
            check_profile(profile, where=f'{where}{method}.{wheel}.')
            profiles[method][wheel] = profile
    return Scenario(name=name, duration_s=float(duration), profiles=profiles, pre_mesh=pre_mesh)


def _pre_mesh_from(section: Any, where: str) -> PreMeshConfig:
    """The ``pre_mesh`` namespace (absent: disabled), bounds checked, one line per error."""
    if section is None:
        return PreMeshConfig()
    if not isinstance(section, dict):
        raise ParameterError(f'{where}pre_mesh: expected a mapping (enabled, motor_torque_nm, '
                             'max_abs_torque_nm, tolerance_rad, debounce_samples, hold_s, '
                             'timeout_s)')
    cfg = build_dataclass(PreMeshConfig, flatten(section), where=f'{where}pre_mesh.')
    check_pre_mesh(cfg, where=f'{where}pre_mesh.')
    return cfg


def load_scenario(path: str | Path, node_name: str = 'rgiwm_reference') -> Scenario:
    """Read the ``scenario`` namespace of ``node_name`` from a ROS-convention YAML file."""
    params = read_ros_parameters(path, node_name)
    section = params.get('scenario')
    if not isinstance(section, dict):
        raise ParameterError(f'{path}: scenario: missing the "scenario" parameter namespace')
    return scenario_from_mapping(section, where=f'{path}: scenario.')


def main(argv=None) -> int:
    """``python -m rgiwm_control.reference FILE``: check a scenario file and print its name
    (for shell scripts that name bags after it); a bad file is one line on stderr and exit 2."""
    def _main(argv):
        ap = ArgumentParser(prog='rgiwm_control.reference',
                            description='Check a scenario file and print its name.')
        ap.add_argument('file', type=existing_file, help='scenario parameter file')
        ap.add_argument('--node-name', default='rgiwm_reference',
                        help='node section to read (default rgiwm_reference)')
        args = ap.parse_args(argv)
        print(load_scenario(args.file, args.node_name).name)
        return 0
    return run_cli(_main, argv, 'rgiwm_control.reference')


if __name__ == '__main__':
    import sys
    sys.exit(main())
