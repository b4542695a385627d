"""The simulated car's parameters: the one definition every reader uses (no ROS import).

``WheelParams`` (one rear RG-IWM, its tyre and its share of the vehicle) and ``PlantParams``
(the car: wheels, slip epsilon, time step, encoders), with paper Table III as the defaults,
and ``load_plant_params``, the one reader of a plant parameter file (rgiwm_sim's
config/plant.yaml layout). The simulator, the fake car, the bag report and the sweeps all take
their plant values from here, and only from here (``rgiwm_sim.plant`` holds the physics only;
tests/test_package_imports.py fails on these names imported from anywhere else).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Mapping

from rgiwm_common.contract import WHEELS
from rgiwm_common.params import ParameterError, build_dataclass, flatten, read_ros_parameters

__all__ = ['WheelParams', 'PlantParams', 'WHEEL_NAMES', 'ROAD_SURFACES', 'MAX_DEAD_TIME_PERIODS',
           'plant_params_from_mapping', 'load_plant_params']

#: The wheel names of a plant file by default: the contract's wheels.
WHEEL_NAMES = WHEELS

#: Magic-formula presets (B, C, D, E) per road surface, longitudinal, D = peak mu: the widely
#: quoted presets of MathWorks' "Tire-Road Interaction (Magic Formula)" block
#: (/work/shared/notes/car-effects.md, docs/model.md). ``custom`` = the magic_b..magic_e fields
#: (by default the paper's tyre, sec. IV-B).
ROAD_SURFACES: dict[str, tuple[float, float, float, float] | None] = {
    'custom': None,
    'dry_asphalt': (10.0, 1.9, 1.0, 0.97),
    'wet_asphalt': (12.0, 2.3, 0.82, 1.0),
    'snow': (5.0, 2.0, 0.3, 1.0),
    'ice': (4.0, 2.0, 0.1, 1.0),
}

#: Most integrator steps per control period: 1000 (h = 1 us at T = 1 ms) costs ~100 times
#: the default 10 per step; 10^8 made a run that never ended. The RK4 steps of the stiff joint
#: (600 N m/rad) converge long before (docs/model.md).
SUBSTEPS_MAX = 1000

#: Bounds of slip_epsilon_mps [m/s] (PlantParams).
SLIP_EPSILON_BOUNDS = {'gt': 0.0, 'max': 0.1}

#: The longest inverter dead time the plant kernel buffers [control periods].
MAX_DEAD_TIME_PERIODS = 8


@dataclass(frozen=True)
class WheelParams:
    """One rear RG-IWM, its tyre and its share of the vehicle. Defaults: paper Table III."""

    # Bounds (every field has both ends, checked when a file is read; docs/model.md
    # "Parameter bounds"): physically possible for a road vehicle's wheel drive, about ten
    # times beyond the largest real value, so that a unit or typing error (g instead of kg,
    # a missing decimal point) stops the run with the field's name instead of simulating a
    # car that cannot exist.
    #: Jm [kg m^2]: an in-wheel motor's rotor is < 1 kg m^2 (Table III: 0.3); (0, 10].
    motor_inertia_kgm2: float = field(default=0.3, metadata={'gt': 0.0, 'max': 10.0})
    #: Jl [kg m^2]: wheel, tyre and hub, ~1-3 on a car, ~20 on a truck (Table III: 1.13);
    #: (0, 100].
    load_inertia_kgm2: float = field(default=1.13, metadata={'gt': 0.0, 'max': 100.0})
    #: K [N m/rad]: a drive shaft is 10^3..10^5 (Table III: 600); (0, 10^6] (the default
    #: step h = 0.1 ms still resolves sqrt(K/Jm) = 1.8e3 rad/s at 10^6 and Jm 0.3).
    joint_stiffness_nm_per_rad: float = field(default=600.0, metadata={'gt': 0.0, 'max': 1e6})
    #: L [rad], motor side (Table III: 0.0366); [0, 1] (a gear with a gap of 57 degrees is
    #: not a gear; the controller's nominal_backlash_width_rad has the same bound).
    backlash_width_rad: float = field(default=0.0366, metadata={'min': 0.0, 'max': 1.0})
    #: g [1]: wheel hub reductions are 1..~15 (Table III: 4.1739); (0, 100].
    gear_ratio: float = field(default=4.1739, metadata={'gt': 0.0, 'max': 100.0})
    #: Contact damping c [N m s/rad] of the Modelica ElastoBacklash kind; 0 = the paper's model.
    #: Limited so that the contact never pulls: Ts keeps the sign of bl(dtheta). [0, 10^4]
    #: (critical damping of the Table III joint is 2 sqrt(K Jm) = 27).
    contact_damping_nms_per_rad: float = field(default=0.0, metadata={'min': 0.0, 'max': 1e4})
    #: r [m] (Table III: 0.3); (0, 2] (the largest mining-truck tyres are ~1.8 m).
    tire_radius_m: float = field(default=0.3, metadata={'gt': 0.0, 'max': 2.0})
    #: N: half of the vehicle normal force, on this wheel [N]; [0, 10^5] (10 t on one wheel).
    normal_force_n: float = field(default=6370.0, metadata={'min': 0.0, 'max': 1e5})
    #: M: half of the vehicle mass, carried by this wheel [kg]; (0, 10^4] (as normal_force_n).
    vehicle_mass_share_kg: float = field(default=650.0, metadata={'gt': 0.0, 'max': 1e4})
    #: B of eq. (9), stiffness factor [1]: road tyres 4..15 (sec. IV-B: 11.43); (0, 100].
    magic_b: float = field(default=11.43, metadata={'gt': 0.0, 'max': 100.0})
    #: C of eq. (9), shape factor [1]: 1.3-2.3 (sec. IV-B: 1.314; the wet_asphalt preset 2.3);
    #: (0, 3] (C arctan reaches C pi/2: much beyond 2 the force turns negative at large slip).
    magic_c: float = field(default=1.314, metadata={'gt': 0.0, 'max': 3.0})
    #: D: peak friction coefficient (1.0 dry asphalt, about 0.5 wet, 0.2 snow); [0, 3] (racing
    #: slicks reach ~1.8).
    magic_d: float = field(default=1.0, metadata={'min': 0.0, 'max': 3.0})
    #: E of eq. (9), curvature factor [1] (sec. IV-B: -0.225); [-10, 1] (Pacejka: E <= 1, or
    #: the curve folds back; below -10 the peak is a cusp).
    magic_e: float = field(default=-0.225, metadata={'min': -10.0, 'max': 1.0})
    #: False removes the tyre (the wheel turns freely): for analytic tests of the drivetrain.
    tire_enabled: bool = True
    #: Driving resistance Fr = crr N + c_aero V|V| on this wheel's share (paper: neglected, 0).
    #: crr [1]: 0.01 on asphalt, 0.3 in sand; [0, 0.5].
    rolling_resistance_coefficient: float = field(default=0.0, metadata={'min': 0.0, 'max': 0.5})
    #: c_aero [N s^2/m^2], this wheel's share of rho cd A / 2: ~0.2 for a car; [0, 10].
    aero_drag_n_per_mps2: float = field(default=0.0, metadata={'min': 0.0, 'max': 10.0})
    #: Initial position in the gap as a fraction of L/2: -1 = coast flank (paper sec. IV-B), 0 =
    #: middle, +1 = driving flank. The torsion angle starts at initial_gap_position * L/2.
    initial_gap_position: float = field(default=-1.0, metadata={'min': -1.0, 'max': 1.0})
    # -- what the real car adds (docs/model.md "Car effects"); every one off by default --------
    #: Road surface of this wheel: ``custom`` uses magic_b..magic_e; a preset of ROAD_SURFACES
    #: (dry_asphalt, wet_asphalt, snow, ice) replaces them (then magic_* must not be set).
    road_surface: str = field(default='custom', metadata={'choices': tuple(ROAD_SURFACES)})
    #: White noise added to the motor-side encoder's angle before the 20-bit count, sigma in
    #: counts of that encoder (est. 1 count; 0 = off).
    motor_encoder_noise_counts: float = field(default=0.0, metadata={'min': 0.0, 'max': 1000.0})
    #: The same for the load-side encoder [counts].
    load_encoder_noise_counts: float = field(default=0.0, metadata={'min': 0.0, 'max': 1000.0})
    #: Once-per-revolution eccentricity error of the motor encoder, amplitude [arcsec]
    #: (error = A sin(theta_m + phase); Heidenhain +-412 e/D: 10-20 arcsec; 0 = off).
    motor_encoder_eccentricity_arcsec: float = field(default=0.0,
                                                     metadata={'min': 0.0, 'max': 3600.0})
    motor_encoder_eccentricity_phase_rad: float = field(
        default=0.0, metadata={'min': -2.0 * math.pi, 'max': 2.0 * math.pi})
    #: The same for the load encoder (error = A sin(theta_l + phase)) [arcsec].
    load_encoder_eccentricity_arcsec: float = field(default=0.0,
                                                    metadata={'min': 0.0, 'max': 3600.0})
    load_encoder_eccentricity_phase_rad: float = field(
        default=0.0, metadata={'min': -2.0 * math.pi, 'max': 2.0 * math.pi})
    #: Inverter dead time [control periods]: the command of period k acts from period k + n
    #: (est. 1 for a torque command over CAN; 0 = off).
    inverter_dead_time_periods: int = field(default=0,
                                            metadata={'min': 0, 'max': MAX_DEAD_TIME_PERIODS})
    #: Inverter first-order lag tau [s]: dTm/dt = (Tm_cmd - Tm)/tau (1 kHz current loop:
    #: 0.16 ms; 0 = off, the torque follows the command at once).
    inverter_lag_time_constant_s: float = field(default=0.0, metadata={'min': 0.0, 'max': 0.1})

    @property
    def half_backlash_rad(self) -> float:
        """L/2 [rad]: the gap is ``-L/2 <= dtheta <= L/2`` (eq. 6), the teeth touch beyond it
        (rgiwm_common.metrics.contact_flank); the one place the half gap is computed."""
        return 0.5 * self.backlash_width_rad

    def tyre_coefficients(self) -> tuple[float, float, float, float]:
        """(B, C, D, E) of eq. (9) in force: the road surface's preset, or magic_b..magic_e."""
        preset = ROAD_SURFACES[self.road_surface]
        return preset if preset is not None else (self.magic_b, self.magic_c, self.magic_d,
                                                  self.magic_e)


@dataclass(frozen=True)
class PlantParams:
    """The simulated car: its wheels, the tyre model's epsilon, the time step and the encoders."""

    wheels: tuple[WheelParams, ...] = (WheelParams(), WheelParams())
    wheel_names: tuple[str, ...] = WHEEL_NAMES
    #: epsilon of eq. (8) [m/s]: the smallest denominator of the slip ratio; (0, 0.1] (larger
    #: changes the slip of a car rolling at walking pace).
    slip_epsilon_mps: float = field(default=1e-5, metadata=SLIP_EPSILON_BOUNDS)
    #: Control period T [s]: motor torque is held over it (zero-order hold).
    control_period_s: float = field(default=1e-3, metadata={'min': 1e-4, 'max': 0.1})
    #: Integrator steps per control period (h = T/substeps); 1..SUBSTEPS_MAX.
    substeps: int = field(default=10, metadata={'min': 1, 'max': SUBSTEPS_MAX})
    #: Encoder resolution [bit per revolution], both sides (paper: 20).
    encoder_resolution_bits: int = field(default=20, metadata={'min': 1, 'max': 62})
    #: Seed of the encoder noise: the noise of (wheel index, side, sample k) is a fixed function
    #: of it (counter-based, rgiwm_sim.plant.encoder_noise_normal), so a run is reproducible and
    #: every path (node, fake car, batch) reads the same noise.
    encoder_noise_seed: int = field(default=0, metadata={'min': 0, 'max': 2**63 - 1})

    def __post_init__(self) -> None:
        if len(self.wheels) != len(self.wheel_names) or not self.wheels:
            raise ParameterError(
                f'wheel_names: {len(self.wheel_names)} names for {len(self.wheels)} wheels')

    @classmethod
    def table3(cls) -> PlantParams:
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
        # A road-surface preset sets B, C, D, E: magic_* written in its own namespace (or, for
        # a shared preset, in the wheel's) contradict it; a wheel's preset wins over shared ones.
        own = flatten(override) if 'road_surface' in flatten(override) else values
        surface = values.get('road_surface', 'custom')
        typed = sorted(k for k in own if k.startswith('magic_'))
        if surface != 'custom' and typed:
            ns = name if 'road_surface' in flatten(override) else 'wheel'
            raise ParameterError(f'{where}{ns}.road_surface: the preset {surface!r} sets B, C, D, '
                                 f'E; remove {", ".join(typed)} there or use road_surface: custom')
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
    slip_epsilon_mps: float = field(default=1e-5, metadata=SLIP_EPSILON_BOUNDS)
    control_period_s: float = field(default=1e-3, metadata={'min': 1e-4, 'max': 0.1})
    substeps: int = field(default=10, metadata={'min': 1, 'max': SUBSTEPS_MAX})
    encoder_resolution_bits: int = field(default=20, metadata={'min': 1, 'max': 62})
    encoder_noise_seed: int = field(default=0, metadata={'min': 0, 'max': 2**63 - 1})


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
