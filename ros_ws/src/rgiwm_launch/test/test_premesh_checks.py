"""The launcher's cross-file checks for the pre-meshing start (issue 12): the controller's
nominal backlash width against the plant's, the tolerance inside the nominal half gap."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from rgiwm_launch.checks import CheckError, check_run_files, load_run_files

SRC = Path(__file__).resolve().parents[2]
PAPER = SRC / 'rgiwm_control/config/paper_start.yaml'
EXPERIMENT = SRC / 'rgiwm_control/config/experiment.yaml'
PLANT = SRC / 'rgiwm_sim/config/plant.yaml'
EXPERIMENT_PLANT = SRC / 'rgiwm_sim/config/plant_experiment.yaml'
CONTROLLER = SRC / 'rgiwm_control/config/controller.yaml'


def _edited(src: Path, dst: Path, section: str, edit) -> Path:
    doc = yaml.safe_load(src.read_text(encoding='utf-8'))
    edit(doc[section]['ros__parameters'])
    dst.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return dst


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_the_experiment_files_agree(method):
    check_run_files(load_run_files(EXPERIMENT, EXPERIMENT_PLANT, CONTROLLER), method)
    check_run_files(load_run_files(EXPERIMENT, PLANT, CONTROLLER), method)


def test_nominal_backlash_differing_from_the_plant_names_both_files(tmp_path):
    ctl = _edited(CONTROLLER, tmp_path / 'ctl.yaml', 'rgiwm_controller',
                  lambda p: p['controller'].update(nominal_backlash_width_rad=0.04))
    with pytest.raises(CheckError) as err:
        check_run_files(load_run_files(EXPERIMENT, EXPERIMENT_PLANT, ctl), 'proposed')
    assert str(err.value) == (f'{EXPERIMENT_PLANT}: plant.rear_left.backlash_width_rad = 0.0366 '
                              f'rad differs from {ctl}: controller.nominal_backlash_width_rad = '
                              '0.04 rad (wheel rear_left)')
    # without pre-meshing nothing uses the nominal width: a study with another plant backlash
    # than the controller's nominal one stays possible
    check_run_files(load_run_files(PAPER, EXPERIMENT_PLANT, ctl), 'proposed')


def test_tolerance_outside_the_half_gap(tmp_path):
    ctl = _edited(CONTROLLER, tmp_path / 'ctl.yaml', 'rgiwm_controller',
                  lambda p: p['controller'].update(nominal_backlash_width_rad=0.01))
    plant = _edited(EXPERIMENT_PLANT, tmp_path / 'plant.yaml', 'rgiwm_sim',
                    lambda p: p['plant']['wheel'].update(backlash_width_rad=0.01))
    scen = _edited(EXPERIMENT, tmp_path / 's.yaml', 'rgiwm_reference',
                   lambda p: p['scenario']['pre_mesh'].update(tolerance_rad=0.006))
    with pytest.raises(CheckError) as err:
        check_run_files(load_run_files(scen, plant, ctl), 'proposed')
    assert str(err.value) == (f'{scen}: scenario.pre_mesh.tolerance_rad = 0.006 rad is not '
                              f'below half of {ctl}: controller.nominal_backlash_width_rad = '
                              '0.01 rad (0.005 rad)')
