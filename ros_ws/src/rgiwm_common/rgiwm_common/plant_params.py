"""The simulated car's parameters: the one definition every reader uses (no ROS import).

``WheelParams`` (one rear RG-IWM, its tyre and its share of the vehicle) and ``PlantParams``
(the car: wheels, slip epsilon, time step, encoders), with paper Table III as the defaults,
and ``load_plant_params``, the one reader of a plant parameter file (rgiwm_sim's
config/plant.yaml layout). The simulator, the fake car, the bag report and the sweeps all take
their plant values from here; ``rgiwm_sim.plant`` re-exports these names next to the physics.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from rgiwm_common.contract import WHEELS
from rgiwm_common.params import ParameterError, build_dataclass, flatten, read_ros_parameters

__all__ = ['WheelParams', 'PlantParams', 'WHEEL_NAMES', 'plant_params_from_mapping',
           'load_plant_params']

#: The wheel names of a plant file by default: the contract's wheels.
WHEEL_NAMES = WHEELS


@dataclass(frozen=True)
class WheelParams:
    """One rear RG-IWM, its tyre and its share of the vehicle. Defaults: paper Table III."""

    motor_inertia_kgm2: float = field(default=0.3, metadata={'gt': 0.0})
    load_inertia_kgm2: float = field(default=1.13, metadata={'gt': 0.0})
    joint_stiffness_nm_per_rad: float = field(default=600.0, metadata={'gt': 0.0})
    backlash_width_rad: float = field(default=0.0366, metadata={'min': 0.0})
    gear_ratio: float = field(default=4.1739, metadata={'gt': 0.0})
    #: Contact damping c [N m s/rad] of the Modelica ElastoBacklash kind; 0 = the paper's model.
    #: Limited so that the contact never pulls: Ts keeps the sign of bl(dtheta).
    contact_damping_nms_per_rad: float = field(default=0.0, metadata={'min': 0.0})
    tire_radius_m: float = field(default=0.3, metadata={'gt': 0.0})
    #: N: half of the vehicle normal force, on this wheel.
    normal_force_n: float = field(default=6370.0, metadata={'min': 0.0})
    #: M: half of the vehicle mass, carried by this wheel.
    vehicle_mass_share_kg: float = field(default=650.0, metadata={'gt': 0.0})
    magic_b: float = 11.43
    magic_c: float = 1.314
    #: D: peak friction coefficient (1.0 dry asphalt, about 0.5 wet, 0.2 snow).
    magic_d: float = field(default=1.0, metadata={'min': 0.0})
    magic_e: float = -0.225
    #: False removes the tyre (the wheel turns freely): for analytic tests of the drivetrain.
    tire_enabled: bool = True
    #: Driving resistance Fr = crr N + c_aero V|V| on this wheel's share (paper: neglected, 0).
    rolling_resistance_coefficient: float = field(default=0.0, metadata={'min': 0.0})
    aero_drag_n_per_mps2: float = field(default=0.0, metadata={'min': 0.0})
    #: Initial position in the gap as a fraction of L/2: -1 = coast flank (paper sec. IV-B), 0 =
    #: middle, +1 = driving flank. The torsion angle starts at initial_gap_position * L/2.
    initial_gap_position: float = field(default=-1.0, metadata={'min': -1.0, 'max': 1.0})


@dataclass(frozen=True)
class PlantParams:
    """The simulated car: its wheels, the tyre model's epsilon, the time step and the encoders."""

    wheels: tuple[WheelParams, ...] = (WheelParams(), WheelParams())
    wheel_names: tuple[str, ...] = WHEEL_NAMES
    #: epsilon of eq. (8) [m/s]: the smallest denominator of the slip ratio.
    slip_epsilon_mps: float = field(default=1e-5, metadata={'gt': 0.0})
    #: Control period T [s]: motor torque is held over it (zero-order hold).
    control_period_s: float = field(default=1e-3, metadata={'gt': 0.0})
    #: Integrator steps per control period (h = T/substeps).
    substeps: int = field(default=10, metadata={'min': 1})
    #: Encoder resolution [bit per revolution], both sides (paper: 20).
    encoder_resolution_bits: int = field(default=20, metadata={'min': 1, 'max': 62})

    def __post_init__(self) -> None:
        if len(self.wheels) != len(self.wheel_names) or not self.wheels:
            raise ParameterError(
                f'wheel_names: {len(self.wheel_names)} names for {len(self.wheels)} wheels')

    @classmethod
    def table3(cls) -> 'PlantParams':
        """The paper's simulation parameters (Table III) for both rear wheels."""
        return cls()

    @property
    def step_s(self) -> float:
        """The integrator step h [s]."""
        return self.control_period_s / self.substeps

    @property
    def vehicle_mass_kg(self) -> float:
        """Mass of the body that all wheels share [kg]."""
        return math.fsum(w.vehicle_mass_share_kg for w in self.wheels)

    def wheel(self, name: str) -> WheelParams:
        """Parameters of the wheel called ``name``."""
        return self.wheels[self.wheel_names.index(name)]


_TOP_FIELDS = {f.name for f in dataclasses.fields(PlantParams)} - {'wheels'}


def plant_params_from_mapping(params: Mapping[str, Any], where: str = '') -> PlantParams:
    """Build PlantParams from a ``ros__parameters`` mapping.

    Layout: top-level fields of PlantParams, a ``wheel`` namespace with the WheelParams shared by
    every wheel, and one optional namespace per wheel name with that wheel's overrides.
    """
    params = dict(params)
    names = params.get('wheel_names', list(WHEEL_NAMES))
    top = {k: v for k, v in params.items() if k in _TOP_FIELDS}
    shared = params.pop('wheel', {}) or {}
    if not isinstance(shared, dict):
        raise ParameterError(f'{where}wheel: must be a mapping of wheel parameters')
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ParameterError(f'{where}wheel_names: expected a list of strings, got {names!r}')
    wheels = []
    for name in names:
        override = params.get(name, {}) or {}
        if not isinstance(override, dict):
            raise ParameterError(f'{where}{name}: must be a mapping of wheel parameters')
        values = {**flatten(shared), **flatten(override)}
        # Report the namespace where the bad key was written.
        for key in values:
            ns = name if key in flatten(override) else 'wheel'
            build_dataclass(WheelParams, {key: values[key]}, where=f'{where}{ns}.')
        wheels.append(build_dataclass(WheelParams, values, where=f'{where}{name}.'))
    unknown = set(params) - _TOP_FIELDS - set(names)
    if unknown:
        key = sorted(unknown)[0]
        raise ParameterError(f'{where}{key}: unknown parameter (known: '
                             f'{", ".join(sorted(_TOP_FIELDS | {"wheel", *names}))})')
    kwargs = {k: v for k, v in top.items() if k != 'wheel_names'}
    base = build_dataclass(_PlantTop, kwargs, where=where)
    return PlantParams(wheels=tuple(wheels), wheel_names=tuple(names),
                       **dataclasses.asdict(base))


@dataclass(frozen=True)
class _PlantTop:
    slip_epsilon_mps: float = field(default=1e-5, metadata={'gt': 0.0})
    control_period_s: float = field(default=1e-3, metadata={'gt': 0.0})
    substeps: int = field(default=10, metadata={'min': 1})
    encoder_resolution_bits: int = field(default=20, metadata={'min': 1, 'max': 62})


def load_plant_params(path: str | Path, node_name: str = 'rgiwm_sim') -> PlantParams:
    """Read the plant parameters of ``node_name`` from a ROS-convention YAML file.

    Only the ``plant`` namespace of the node's parameters is read (the node keeps its own
    scheduling parameters beside it). Raises ParameterError naming the file and the field.
    """
    params = read_ros_parameters(path, node_name)
    plant = params.get('plant')
    if not isinstance(plant, dict):
        raise ParameterError(f'{path}: plant: missing the "plant" parameter namespace')
    return plant_params_from_mapping(plant, where=f'{path}: plant.')
