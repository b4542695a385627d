"""The simulator node's own settings (namespace ``sim`` of its parameter file). No ROS import:
the launcher's pre-start check (rgiwm_launch check) reads them with the same bounds as the node,
so a bad value is one line and exit 2 before any node starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rgiwm_common import ParameterError, build_dataclass, flatten, read_ros_parameters
from rgiwm_common.batch import RECORDER_BATCH_STEPS_BOUNDS
from rgiwm_common.plant_params import PlantParams, load_plant_params

__all__ = ['MODES', 'SimSettings', 'load_sim_config']

MODES = ('lockstep', 'realtime')

@dataclass(frozen=True)
class SimSettings:
    """Scheduling of the simulator node (namespace ``sim`` of its parameter file)."""

    mode: str = field(default='lockstep', metadata={'choices': MODES})
    #: Simulation time after which the node ends the run [s]; 0 runs until stopped.
    duration_s: float = field(default=10.0, metadata={'min': 0.0, 'max': 86400.0})
    #: Lockstep: wall time to wait for a wheel's command before ending the run [s];
    #: 0.01..600 (a loaded machine answers within ~0.1 s; longer only hides a hung graph).
    lockstep_timeout_s: float = field(default=5.0, metadata={'min': 0.01, 'max': 600.0})
    #: Lockstep: wall time to wait for the subscribers before step 0 [s]; 0.1..600.
    startup_timeout_s: float = field(default=30.0, metadata={'min': 0.1, 'max': 600.0})
    #: Recorders that must be listening before step 0 (0 or 1 in the scripts); 0..10.
    expected_recorders: int = field(default=0, metadata={'min': 0, 'max': 10})
    #: Period of /clock in simulation time [s] (a multiple of the control period); <= 1 s.
    clock_period_s: float = field(default=0.01, metadata={'gt': 0.0, 'max': 1.0})
    #: Print progress every this much simulation time [s]; 0: never; <= 3600.
    progress_period_s: float = field(default=1.0, metadata={'min': 0.0, 'max': 3600.0})
    #: Ground-truth samples per <wheel>/ground_truth message (a WheelGroundTruthArray; issue
    #: 13): 1..100 control steps; the partial batch goes out at the end of the run.
    recorder_batch_steps: int = field(default=10, metadata=RECORDER_BATCH_STEPS_BOUNDS)


def load_sim_config(path: str | Path | None) -> tuple[PlantParams, SimSettings]:
    """Plant parameters and settings from the node's parameter file (defaults without one)."""
    if not path:
        return PlantParams.table3(), SimSettings()
    params = read_ros_parameters(path, 'rgiwm_sim')
    unknown = sorted(set(params) - {'plant', 'sim'})
    if unknown:
        raise ParameterError(f'{path}: {unknown[0]}: unknown parameter namespace '
                             '(expected plant, sim)')
    # The plant namespace through the one plant reader; the sim namespace is the node's own.
    plant = load_plant_params(path, 'rgiwm_sim')
    settings = build_dataclass(SimSettings, flatten(params.get('sim') or {}),
                               where=f'{path}: sim.')
    return plant, settings
