"""Start-up checks across the parameter files of a run. No ROS.

Every file is read by its own validating reader (rgiwm_common.plant_params.load_plant_params,
rgiwm_control.design.load_controller_params, rgiwm_control.reference.load_scenario), so a bad
field in one file is reported as that reader reports it. Then the files are checked against
each other:

- the plant's ``plant.control_period_s`` equals the controller's ``controller.control_period_s``
  (the controller's filters are discretised for its period; the simulator holds each command
  for its own);
- the scenario's wheels (for every method it names) are the plant's ``plant.wheel_names``, which
  are also the controllers' namespaces and the recorder's wheels;
- the scenario has a profile for the method of the run;
- backlash widths agree wherever two files name one (:func:`check_backlash`; in the ``sim``
  backend the plant names one, and the controller's ``nominal_backlash_width_rad`` joins it
  when the scenario enables pre-meshing, the only user of that width; the ``lab`` backend will
  add the fake car's plant); the pre-meshing tolerance lies inside the nominal half gap;
- the scenario's name is safe as part of a bag's directory name.

A mismatch raises :class:`CheckError` whose message names both files and both fields: the
launcher prints it as one line and exits 2 before any node starts.
"""

from __future__ import annotations

import ipaddress
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from collections.abc import Mapping, Sequence

import can

from rgiwm_common import ParameterError
from rgiwm_common.loopback import NotLoopbackOnlyError, require_loopback_only
from rgiwm_control.design import load_controller_node_settings, load_controller_params
from rgiwm_control.reference import load_scenario
from rgiwm_common.plant_params import load_plant_params
from rgiwm_sim.settings import load_sim_config

__all__ = ['check_can_bus', 'check_torque_limits', 'CheckError', 'RunFiles', 'load_run_files',
           'check_periods', 'check_wheels', 'check_backlash', 'check_scenario_name',
           'check_run_files', 'BacklashSource']

_SAFE_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$')


class CheckError(ValueError):
    """Files of one run disagree (or one is unreadable); the message is the one line to print."""


@dataclass(frozen=True)
class RunFiles:
    """The three parameter files of a run, read and validated each on its own."""

    scenario_file: Path
    plant_file: Path
    controller_file: Path
    scenario: Any
    plant: Any
    controller: Any


def load_run_files(scenario_file: Path, plant_file: Path, controller_file: Path) -> RunFiles:
    """Read all three with their own readers; a ParameterError becomes a CheckError."""
    try:
        scenario = load_scenario(scenario_file)
        plant = load_plant_params(plant_file)
        load_sim_config(plant_file)   # the simulator's own sim namespace, with its bounds
        controller = load_controller_params(controller_file)
        load_controller_node_settings(controller_file)   # the node's own node namespace
    except ParameterError as err:
        raise CheckError(str(err)) from err
    return RunFiles(Path(scenario_file), Path(plant_file), Path(controller_file),
                    scenario, plant, controller)


def check_periods(plant_file: Path, plant_period_s: float, controller_file: Path,
                  controller_period_s: float) -> None:
    """The plant's and the controller's control periods must be equal."""
    if not math.isclose(plant_period_s, controller_period_s, rel_tol=1e-9, abs_tol=0.0):
        raise CheckError(
            f'{controller_file}: controller.control_period_s = {controller_period_s:g} s differs '
            f'from {plant_file}: plant.control_period_s = {plant_period_s:g} s (they must be '
            f'equal)')


def check_wheels(scenario_file: Path, scenario_wheels: Mapping[str, Sequence[str]],
                 plant_file: Path, plant_wheels: Sequence[str]) -> None:
    """Every method of the scenario names exactly the plant's wheels (= controller namespaces)."""
    want = list(plant_wheels)
    for method, wheels in scenario_wheels.items():
        if sorted(wheels) != sorted(want):
            extra = sorted(set(wheels) - set(want))
            missing = sorted(set(want) - set(wheels))
            detail = '; '.join(part for part in (
                f'not in the plant: {", ".join(extra)}' if extra else '',
                f'missing: {", ".join(missing)}' if missing else '') if part)
            raise CheckError(
                f'{scenario_file}: scenario.{method} names wheels [{", ".join(wheels)}], '
                f'{plant_file}: plant.wheel_names is [{", ".join(want)}] (the controllers\' '
                f'namespaces); {detail}')


@dataclass(frozen=True)
class BacklashSource:
    """Backlash widths [rad] per wheel as one file names them (field = the field's path)."""

    file: Path
    field: str
    widths_rad: Mapping[str, float]


def check_backlash(sources: Sequence[BacklashSource]) -> None:
    """Where two sources name a width for the same wheel, the widths must be equal."""
    for i, a in enumerate(sources):
        for b in sources[i + 1:]:
            for wheel in sorted(set(a.widths_rad) & set(b.widths_rad)):
                wa, wb = a.widths_rad[wheel], b.widths_rad[wheel]
                if not math.isclose(wa, wb, rel_tol=1e-9, abs_tol=0.0):
                    raise CheckError(
                        f'{a.file}: {a.field.format(wheel=wheel)} = {wa:g} rad differs from '
                        f'{b.file}: {b.field.format(wheel=wheel)} = {wb:g} rad (wheel {wheel})')


def check_scenario_name(scenario_file: Path, name: str) -> None:
    """The scenario's name becomes part of the bags' directory names: keep it a plain word."""
    if not _SAFE_NAME.match(name):
        raise CheckError(
            f'{scenario_file}: scenario.name: must be 1..64 characters of letters, digits, '
            f'"_", ".", "+", "-", starting with a letter or digit, got {name!r}')


def check_run_files(files: RunFiles, method: str | None = None) -> None:
    """All cross-file checks of the ``sim`` backend (see the module doc)."""
    check_scenario_name(files.scenario_file, files.scenario.name)
    check_periods(files.plant_file, files.plant.control_period_s, files.controller_file,
                  files.controller.control_period_s)
    check_wheels(files.scenario_file,
                 {m: list(w) for m, w in files.scenario.profiles.items()},
                 files.plant_file, files.plant.wheel_names)
    if method is not None and method not in files.scenario.profiles:
        raise CheckError(f'{files.scenario_file}: scenario.{method}: no profiles for the method '
                         f'of this run (the file has: '
                         f'{", ".join(files.scenario.profiles) or "none"})')
    check_backlash([BacklashSource(
        files.plant_file, 'plant.{wheel}.backlash_width_rad',
        {w: files.plant.wheel(w).backlash_width_rad for w in files.plant.wheel_names}),
        *controller_backlash_sources(files)])
    check_pre_mesh_tolerance(files)


# -- pre-meshing: the controller's nominal backlash width -------------------------
def controller_backlash_sources(files: RunFiles) -> list[BacklashSource]:
    """The controller's ``nominal_backlash_width_rad`` (every wheel), when the scenario's
    pre-meshing uses it (without pre-meshing nothing reads it, and a plant study with another
    backlash than the nominal one stays possible)."""
    pre_mesh = getattr(files.scenario, 'pre_mesh', None)
    if pre_mesh is None or not pre_mesh.enabled:
        return []
    width = files.controller.nominal_backlash_width_rad
    return [BacklashSource(files.controller_file, 'controller.nominal_backlash_width_rad',
                           {w: width for w in files.plant.wheel_names})]


def check_pre_mesh_tolerance(files: RunFiles) -> None:
    """The pre-meshing tolerance must lie inside the nominal half gap."""
    pre_mesh = getattr(files.scenario, 'pre_mesh', None)
    if pre_mesh is None or not pre_mesh.enabled:
        return
    half = files.controller.nominal_half_backlash_rad
    if not pre_mesh.tolerance_rad < half:
        raise CheckError(
            f'{files.scenario_file}: scenario.pre_mesh.tolerance_rad = '
            f'{pre_mesh.tolerance_rad:g} rad is not below half of {files.controller_file}: '
            f'controller.nominal_backlash_width_rad = {2 * half:g} rad ({half:g} rad)')


def check_torque_limits(controller_file: Path, controller_limit_nm: float, bridge_file: Path,
                        bridge_limit_nm: float, car_file: Path | None = None,
                        inverter_limit_nm: float | None = None) -> None:
    """The torque limits must nest: controller <= bridge (<= the fake car's inverter).

    The controller saturates its command at ``motor_torque_limit_nm`` (a designed limit); the
    bridge latches OVER_LIMIT (zero torque, not clamped) beyond ``safety.max_abs_torque_nm``, a
    backstop against a broken controller; the inverter faults beyond its own limit. A
    controller allowed more than the bridge turns a healthy saturated command into a latched
    fault (seen in real time: 177 OVER_LIMIT in 10 s with 200 N m against 100 N m).
    """
    if controller_limit_nm > bridge_limit_nm:
        raise CheckError(
            f'{controller_file}: controller.motor_torque_limit_nm = {controller_limit_nm:g} N m '
            f'exceeds {bridge_file}: safety.max_abs_torque_nm = {bridge_limit_nm:g} N m (the '
            f'bridge latches zero torque beyond it: the controller\'s limit must be <= the '
            f'bridge\'s)')
    if inverter_limit_nm is not None and bridge_limit_nm > inverter_limit_nm:
        raise CheckError(
            f'{bridge_file}: safety.max_abs_torque_nm = {bridge_limit_nm:g} N m exceeds '
            f'{car_file}: inverter_max_abs_torque_nm = {inverter_limit_nm:g} N m (the bridge '
            f'must stop a command before the inverter faults on it)')


#: The MTU of a CAN FD capable socketcan interface (``sizeof(struct canfd_frame)``); a classic
#: CAN interface has CAN_MTU = 16 (linux/can.h).
CANFD_MTU = 72
#: The command that sets a car's interface up as the DBC says: arbitration 1 Mbit/s, data phase
#: 2 Mbit/s, CAN FD on (docs/can.md, "The bus").
CAN_LINK_UP = 'ip link set {channel} up type can bitrate 1000000 dbitrate 2000000 fd on'


def check_can_bus(interface: str, channel: str, lab: bool,
                  sys_class_net: Path = Path('/sys/class/net')) -> None:
    """The CAN bus of a lab or car run exists and is up (before anything starts).

    ``interface`` must be one of python-can's interfaces. ``socketcan``: ``channel`` must be a
    network interface of this namespace (``/sys/class/net/<channel>``) that is up (IFF_UP in
    its flags) and CAN FD capable (its MTU is ``CANFD_MTU`` = 72, the size of the kernel's
    ``struct canfd_frame``; a classic CAN interface has 16): the encoder frames are CAN FD
    frames (docs/can.md). Set it up with ``{CAN_LINK_UP}``.
    ``udp_multicast``: ``channel`` must be a multicast group address, and this network
    namespace must hold nothing but lo (rgiwm_common.loopback). ``virtual`` only for the
    lab (one process: the bridge would talk to nobody on the car).
    """
    known = set(can.interfaces.VALID_INTERFACES)
    if interface not in known:
        raise CheckError(f'--interface: unknown python-can interface {interface!r} (known: '
                         f'{", ".join(sorted(known))})')
    if interface == 'socketcan':
        if not re.match(r'^[A-Za-z0-9_.:-]{1,15}$', channel or ''):
            raise CheckError(f'--channel: not a network interface name: {channel!r}')
        dev = sys_class_net / channel
        if not dev.exists():
            raise CheckError(f'--channel: CAN interface {channel} does not exist here (see '
                             f'`ip link`; on the car: {CAN_LINK_UP.format(channel=channel)})')
        try:
            flags = int((dev / 'flags').read_text().strip(), 16)
        except (OSError, ValueError):
            flags = 0
        if not flags & 0x1:
            raise CheckError(f'--channel: CAN interface {channel} is down '
                             f'({CAN_LINK_UP.format(channel=channel)})')
        try:
            mtu: int | None = int((dev / 'mtu').read_text().strip())
        except (OSError, ValueError):
            mtu = None
        if mtu != CANFD_MTU:
            raise CheckError(f'--channel: CAN interface {channel} is not CAN FD capable (MTU '
                             f'{mtu if mtu is not None else "unknown"}, CAN FD needs '
                             f'{CANFD_MTU}: the encoder frames are CAN FD; '
                             f'{CAN_LINK_UP.format(channel=channel)})')
    elif interface == 'udp_multicast':
        try:
            ok = ipaddress.ip_address(channel).is_multicast
        except ValueError:
            ok = False
        if not ok:
            raise CheckError(f'--channel: udp_multicast needs a multicast group address '
                             f'(e.g. 239.74.163.2), got {channel!r}')
        try:
            require_loopback_only('--interface udp_multicast')
        except NotLoopbackOnlyError as err:
            raise CheckError(str(err)) from None
    elif interface == 'virtual' and not lab:
        raise CheckError('--interface: virtual connects buses inside one process only; '
                         'not a car\'s bus')
