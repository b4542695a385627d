"""Files whose paths hold characters that YAML reads specially (``: ``, `` #``, quotes, spaces,
unicode) reach every node byte for byte: scripts/sim.sh end to end.

A path given as ``-p params_file:=PATH`` is parsed as YAML by rcl: `` #`` starts a comment, so
``.../plant.yaml #real.yaml`` silently became ``.../plant.yaml``, another file. Here that other
file exists (the decoy) and differs from the real one in what the simulator prints: its
progress lines every 0.5 s of simulation time instead of 1 s. Inside the private network
namespace of scripts/test.sh; assertions on exit codes and lines, not on time.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest
from rgiwm_nodetest import CONTROLLER_FILE, PLANT_FILE, ROOT, SCENARIO_FILE, edited_params

HANG_S = 600.0


@pytest.mark.parametrize('odd', ["sp ace ünï #x", "a: b 'q' \"d\" #e [f]"])
def test_sim_sh_runs_the_files_it_was_given(tmp_path, odd):
    d = tmp_path / odd
    d.mkdir()
    real = edited_params(PLANT_FILE, d / 'plant.yaml #real.yaml', 'rgiwm_sim',
                         lambda p: p['sim'].update(progress_period_s=0.5))
    shutil.copy(PLANT_FILE, d / 'plant.yaml')          # the decoy, where a ` #` cut leads
    scenario = d / "scenario: 'ü'.yaml"
    controller = d / 'controller #c.yaml'
    shutil.copy(SCENARIO_FILE, scenario)
    shutil.copy(CONTROLLER_FILE, controller)
    bags = tmp_path / 'bags'
    done = subprocess.run(
        ['bash', str(ROOT / 'scripts' / 'sim.sh'), '--methods', 'proposed', '--duration', '3',
         '--plant', str(real), '--scenario', str(scenario), '--controller', str(controller),
         '--bags-dir', str(bags)], cwd=ROOT, capture_output=True, text=True, timeout=HANG_S,
        env={**os.environ, 'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 0, done.stderr[-3000:]
    (session,) = bags.glob('*_comparison')
    sim_log = (session / 'logs' / 'proposed' / 'sim.log').read_text(encoding='utf-8')
    # the real plant file's progress period (the decoy's would give 1.00 and 2.00 only)
    assert 't =   0.50 s' in sim_log and 't =   1.50 s' in sim_log, sim_log[-2000:]
    # the recorder attached the very files given
    (bag,) = bags.glob('*_proposed')
    attached = sorted(p.name for p in (bag / 'params').iterdir())
    assert {real.name, scenario.name, controller.name} <= set(attached), attached
