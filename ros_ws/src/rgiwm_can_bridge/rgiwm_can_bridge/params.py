"""Parameters of the CAN bridge and of the fake car, read from ROS-convention YAML files.

The fake car (package rgiwm_lab, the car side of the lab) reads its file here, with the bus
and wheel rules of the bridge's; nothing of this module imports it.

No ROS import. Files look like ``config/can_bridge.yaml``::

    can_bridge:
      ros__parameters:
        bus: {interface: socketcan, channel: can0, bitrate: 1000000}
        safety: {command_timeout_s: 0.02, ...}
        ...

Nested mappings are parameter namespaces (``bus.channel``). Every value goes through
``rgiwm_common``'s validating reader: an unknown key, a wrong type or a value out of bounds
raises ``ParameterError`` naming the file and the dotted field.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar
from collections.abc import Mapping

import can

from rgiwm_common import ParameterError, build_dataclass, flatten, read_ros_parameters
from rgiwm_common.batch import RECORDER_BATCH_STEPS_BOUNDS
from rgiwm_common.loopback import NotLoopbackOnlyError, require_loopback_only

from rgiwm_can_bridge.codec import WHEEL_CODES, WHEELS
from rgiwm_can_bridge.safety import (MAX_FRAME_TORQUE_NM, TIMEOUT_MAX_S, TIMEOUT_MIN_S,
                                     SafetyParams)
from rgiwm_can_bridge.sampleclock import LAB_INTERFACES, TimeSourceParams

_TIMEOUT_BOUNDS = {'min': TIMEOUT_MIN_S, 'max': TIMEOUT_MAX_S}

__all__ = ['BusParams', 'BridgeParams', 'FakeCarParams', 'load_bridge_params',
           'load_fake_car_params', 'bus_kwargs', 'ParameterError']

T = TypeVar('T')


@dataclasses.dataclass(frozen=True)
class BusParams:
    """What ``can.Bus(interface=..., channel=..., bitrate=...)`` gets.

    ``socketcan`` on the car (``channel: can0``; the kernel interface's bitrate, set with
    ``ip link``, is the one in force there), ``udp_multicast`` between processes in a private
    network namespace (``channel``: a multicast group, e.g. 239.74.163.2), ``virtual`` in one
    process. ``bitrate`` (bit/s, the arbitration phase) is passed to interfaces that configure
    it; 0 = do not pass. Every bus is opened CAN FD capable (``bus_kwargs``).
    """

    #: one of python-can's interfaces (``can.interfaces.VALID_INTERFACES``): a misspelt name
    #: stops the run when the file is read, not when the bus is opened
    interface: str = dataclasses.field(
        default='socketcan', metadata={'choices': tuple(sorted(can.interfaces.VALID_INTERFACES))})
    #: the interface's channel (a kernel interface, a multicast group, an adapter's index): no
    #: fixed set; the launcher's bus check asks that it exists and is up
    channel: str = 'can0'
    bitrate: int = dataclasses.field(default=1_000_000, metadata={'min': 0, 'max': 1_000_000})


@dataclasses.dataclass(frozen=True)
class BridgeParams:
    """Everything the bridge node reads from its file (node name ``can_bridge``)."""

    bus: BusParams = BusParams()
    safety: SafetyParams = SafetyParams()
    #: the car's sample clock and the clock of the safety checks (rgiwm_can_bridge.sampleclock)
    time_source: TimeSourceParams = TimeSourceParams()
    #: DBC file; '' = the package's config/rgiwm.dbc
    dbc_file: str = ''
    wheels: tuple[str, ...] = WHEELS
    #: alive-counter steps accepted (1 = strict: any lost frame rejects the next one)
    max_counter_delta: int = dataclasses.field(default=1, metadata={'min': 1, 'max': 15})
    #: while a wheel is faulted, a zero-torque frame goes out at least this often (s); at
    #: most half the shortest inverter timeout allowed (50 ms), so one lost frame never trips
    #: an inverter watchdog set as docs/can.md asks
    fault_frame_period_s: float = dataclasses.field(default=0.01,
                                                    metadata={'min': 0.001, 'max': 0.025})
    #: zero-torque frames sent per wheel on shutdown
    shutdown_zero_frames_n: int = dataclasses.field(default=3, metadata={'min': 1, 'max': 100})
    #: period of /can_bridge/diagnostics (s, wall time)
    diagnostics_period_s: float = dataclasses.field(default=1.0,
                                                    metadata={'min': 0.1, 'max': 10.0})
    #: no encoder frame for this long (s) counts as an idle bus (reported, logged rarely);
    #: at least safety.encoder_timeout_s (checked)
    idle_bus_s: float = dataclasses.field(default=1.0, metadata={'min': 0.01, 'max': 10.0})
    #: the same warning is logged at most once per this period (s)
    log_throttle_s: float = dataclasses.field(default=10.0, metadata={'min': 0.1, 'max': 3600.0})
    #: > 0 (the car): listen to the torque commands only once encoder samples of every wheel
    #: were published, and refuse to run (exit 2) when that has not happened this long (s)
    #: after the bus was opened; a controller arms only when the hardware side listens, so no
    #: controller arms before the encoders are seen. 0: listen from the start (the lab, where
    #: the fake car waits for the armed controllers before its first sample)
    encoders_before_commands_s: float = dataclasses.field(default=0.0,
                                                          metadata={'min': 0.0, 'max': 60.0})


@dataclasses.dataclass(frozen=True)
class FakeCarParams:
    """The car side over CAN (node name ``fake_car``): inverters, plant, encoders."""

    bus: BusParams = BusParams(interface='udp_multicast', channel='239.74.163.2', bitrate=0)
    dbc_file: str = ''
    wheels: tuple[str, ...] = WHEELS
    #: control period = encoder frame period (s)
    period_s: float = dataclasses.field(default=0.001, metadata={'min': 0.0001, 'max': 0.1})
    #: the inverter's own watchdog: no valid command for this long (s) -> zero torque, FAULT
    #: (the same bounds as the bridge's timeouts; docs/can.md says what the car needs)
    inverter_timeout_s: float = dataclasses.field(default=0.05, metadata=_TIMEOUT_BOUNDS)
    #: |T_m| above this (N m) -> zero torque, FAULT TORQUE_LIMIT
    inverter_max_abs_torque_nm: float = dataclasses.field(
        default=150.0, metadata={'gt': 0.0, 'max': MAX_FRAME_TORQUE_NM})
    #: an inverter status frame every this many periods
    status_every_n: int = dataclasses.field(default=10, metadata={'min': 1, 'max': 1000})
    max_counter_delta: int = dataclasses.field(default=1, metadata={'min': 1, 'max': 15})
    #: "module:callable" building the plant: callable(period_s) -> object with step(),
    #: encoder_angles_rad() and time_s (see rgiwm_lab.fake_car.PlantLike)
    plant_factory: str = 'rgiwm_lab.fake_car:table3_plant'
    #: a plant parameter file (the simulator's config/plant.yaml layout, e.g. plant_car.yaml
    #: with the car effects): the fake car simulates that car; '' = Table III through plant_factory.
    #: Only with the default plant_factory; its control_period_s must equal period_s.
    plant_file: str = ''
    #: run for this long (s) and stop; 0 = until SIGINT
    duration_s: float = dataclasses.field(default=0.0, metadata={'min': 0.0, 'max': 86400.0})
    #: behind by more than this many periods -> resynchronise the schedule (counted)
    max_lag_periods_n: int = dataclasses.field(default=20, metadata={'min': 1, 'max': 10000})
    #: lockstep only: wall-clock seconds to wait for both answers to one sample before the run
    #: fails (a hung bridge or controller stops virtual time; this ends it)
    lockstep_timeout_s: float = dataclasses.field(default=30.0,
                                                  metadata={'min': 0.1, 'max': 600.0})
    #: the lab car (rgiwm_lab.lab_car) only: ground-truth samples per <wheel>/ground_truth message
    #: (a WheelGroundTruthArray), 1..100; the plain fake car has no ROS side
    recorder_batch_steps: int = dataclasses.field(default=10,
                                                  metadata=RECORDER_BATCH_STEPS_BOUNDS)


def _build(cls: type[T], flat: Mapping[str, Any], where: str) -> T:
    """Build ``cls`` from flat dotted keys; nested dataclass fields take their ``name.`` keys."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    nested = {name for name, f in fields.items()
              if dataclasses.is_dataclass(f.default) and not isinstance(f.default, type)}
    top: dict[str, Any] = {}
    sub: dict[str, dict[str, Any]] = {name: {} for name in nested}
    for key, value in flat.items():
        head, dot, rest = key.partition('.')
        if dot and head in nested:
            sub[head][rest] = value
        elif head in nested:
            raise ParameterError(f'{where}{key}: must be a mapping of parameters')
        else:
            top[key] = value
    kwargs: dict[str, Any] = {}
    for name in nested:
        default = fields[name].default
        values = {f.name: getattr(default, f.name) for f in dataclasses.fields(default)}
        values.update(sub[name])
        kwargs[name] = build_dataclass(type(default), values, where=f'{where}{name}.')
    plain = build_dataclass(cls, top, where=where)
    return dataclasses.replace(plain, **kwargs)


def _check_wheels(wheels: tuple[str, ...], where: str) -> None:
    if not wheels:
        raise ParameterError(f'{where}wheels: at least one wheel')
    for i, wheel in enumerate(wheels):
        if wheel not in WHEEL_CODES:
            raise ParameterError(
                f'{where}wheels[{i}]: unknown wheel {wheel!r} (known: {", ".join(WHEEL_CODES)})')
    if len(set(wheels)) != len(wheels):
        raise ParameterError(f'{where}wheels: a wheel is listed twice')


def load_bridge_params(path: str | Path, node_name: str = 'can_bridge') -> BridgeParams:
    """Read and validate the bridge's parameter file. Raises ParameterError."""
    where = f'{path}: '
    params = _build(BridgeParams, flatten(read_ros_parameters(path, node_name)), where)
    _check_wheels(params.wheels, where)
    if params.idle_bus_s < params.safety.encoder_timeout_s:
        raise ParameterError(
            f'{where}idle_bus_s: must be >= safety.encoder_timeout_s '
            f'({params.safety.encoder_timeout_s:g} s), got {params.idle_bus_s:g}')
    _check_time_source(params, where)
    return params


def _check_time_source(params: BridgeParams, where: str) -> None:
    """Lockstep (virtual time) only on a lab bus; the offset within the counter's range."""
    ts = params.time_source
    if ts.mode == 'lockstep' and params.bus.interface not in LAB_INTERFACES:
        raise ParameterError(
            f'{where}time_source.mode: lockstep (virtual time) is only for a lab bus '
            f'({", ".join(LAB_INTERFACES)}), got bus.interface {params.bus.interface!r}')
    if ts.lockstep_encoder_subscribers and ts.mode != 'lockstep':
        raise ParameterError(
            f'{where}time_source.lockstep_encoder_subscribers: only with mode lockstep (on the '
            f'car a sample is published at once), got {ts.lockstep_encoder_subscribers} with '
            f'mode {ts.mode}')
    if ts.max_offset_s > 8 * ts.sample_period_s:
        raise ParameterError(
            f'{where}time_source.max_offset_s: must be <= 8 sample periods '
            f'({8 * ts.sample_period_s:g} s), got {ts.max_offset_s:g}')


def load_fake_car_params(path: str | Path, node_name: str = 'fake_car') -> FakeCarParams:
    """Read and validate the fake car's parameter file. Raises ParameterError."""
    where = f'{path}: '
    params = _build(FakeCarParams, flatten(read_ros_parameters(path, node_name)), where)
    _check_wheels(params.wheels, where)
    if ':' not in params.plant_factory:
        raise ParameterError(f'{where}plant_factory: expected "module:callable", '
                             f'got {params.plant_factory!r}')
    return params


def bus_kwargs(bus: BusParams) -> dict[str, Any]:
    """Keyword arguments for ``can.Bus``: every bus of rgiwm is opened CAN FD capable (the
    encoder frames are CAN FD, docs/can.md): ``fd=True`` (python-can's keyword of socketcan,
    udp_multicast and the adapters' interfaces), ``protocol=CAN_FD`` for ``virtual``; the
    bitrate only when non-zero.

    ``udp_multicast`` only in a network namespace that holds nothing but lo (asked of the
    kernel, :mod:`rgiwm_common.loopback`; every udp_multicast bus of rgiwm is opened with these
    keywords, so this runs before its socket exists): anything else raises ParameterError, one
    line (a node exits 2 with it)."""
    if bus.interface == 'udp_multicast':
        try:
            require_loopback_only(f'bus.interface udp_multicast ({bus.channel})')
        except NotLoopbackOnlyError as err:
            raise ParameterError(str(err)) from None
    kwargs: dict[str, Any] = {'interface': bus.interface, 'channel': bus.channel}
    if bus.interface == 'virtual':
        kwargs['protocol'] = can.CanProtocol.CAN_FD
    else:
        kwargs['fd'] = True
    if bus.bitrate:
        kwargs['bitrate'] = bus.bitrate
    return kwargs
