"""rgiwm_bags.premesh_data: the pre-meshing summary from controller-state rows, the report's
lines; a bag without pre-meshing has none (so the main job's report does not change)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from rgiwm_bags.premesh_data import format_pre_mesh, load_pre_mesh, summarise

import synthbag

NAN = math.nan
MS = 1_000_000


def _rows(n_pre=150, n_hold=500, n_ref=100, fault=False):
    rows = []
    for k in range(n_pre):
        rows.append((k * MS, 1, -1.5 + 0.01 * k, NAN, NAN))
    if fault:
        return rows + [((n_pre + k) * MS, 3, 0.0, NAN, NAN) for k in range(n_ref)]
    det_s = n_pre * MS * 1e-9
    for k in range(n_hold):
        rows.append(((n_pre + k) * MS, 2, -1.4, det_s, -0.0179))
    for k in range(n_ref):
        rows.append(((n_pre + n_hold + k) * MS, 0, 3.0, det_s, -0.0179))
    return rows


def test_summary_of_a_detection():
    s = summarise('rear_left', list(reversed(_rows())))      # any order in, sorted
    assert s.detected_time_s == pytest.approx(0.150)
    assert s.dtheta_at_detection_rad == -0.0179
    assert s.reference_start_s == pytest.approx(0.650)
    assert s.torque_at_rest_nm == -1.5 and s.torque_at_detection_nm == -1.4
    assert s.max_abs_torque_nm == 1.5 and not s.faulted
    # the ground truth at the reference start tells the flank
    st = np.arange(750) * MS
    dth = np.where(st < 650 * MS, 0.0, -0.0188)
    wheels = {'rear_left': SimpleNamespace(gt_stamp_ns=st, torsion_angle_rad=dth,
                                           half_backlash_rad=np.full(750, 0.5 * 0.0366))}
    (line,) = format_pre_mesh({'rear_left': s}, wheels)
    assert line == ('  rear_left: pre-mesh detected at 0.150 s, dtheta -0.01790 rad; torque '
                    '-1.500 N m (at detection -1.400, largest |Tm| 1.500 N m); reference from '
                    '0.650 s, true dtheta then -0.01880 rad (negative flank)')


def test_summary_of_a_timeout():
    s = summarise('rear_right', _rows(fault=True))
    assert s.faulted and s.fault_time_s == pytest.approx(0.150)
    assert math.isnan(s.detected_time_s) and math.isnan(s.reference_start_s)
    (line,) = format_pre_mesh({'rear_right': s})
    assert line.startswith('  rear_right: PRE-MESH FAILED: no contact on the negative flank; '
                           'timeout at 0.150 s')


def test_no_pre_meshing_no_summary(tmp_path):
    assert summarise('rear_left', [(k * MS, 0, 1.0, NAN, NAN) for k in range(10)]) is None
    bag = tmp_path / 'bag'
    synthbag.write_run(bag, 'proposed')
    assert load_pre_mesh(bag) == {}
    assert load_pre_mesh(tmp_path / 'not_a_bag') == {}
