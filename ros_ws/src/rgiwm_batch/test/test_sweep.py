"""Sweeps: the cases, the result rows, and Dask giving the same numbers as the local run."""

import math

import numpy as np
import pytest

from rgiwm_batch.sweep import RANGES, make_cases, run_cases, summarise


def test_grid_varies_one_parameter_at_a_time():
    cases = make_cases('grid', 0, points=3)
    assert len(cases) == 3 * len(RANGES)
    for case in cases:
        off = [k for k, v in case.values.items() if v != RANGES[k][2]]
        assert len(off) <= 1


def test_monte_carlo_is_seeded_and_in_range():
    a, b = make_cases('monte-carlo', 50, seed=3), make_cases('monte-carlo', 50, seed=3)
    assert [c.values for c in a] == [c.values for c in b]
    for name, (lo, hi, _nom) in RANGES.items():
        xs = np.array([c.values[name] for c in a])
        assert xs.min() >= lo and xs.max() <= hi and xs.std() > 0


def test_nominal_case_reproduces_the_paper_comparison_shape():
    nominal = make_cases('grid', 0, points=3)[1]   # backlash at its nominal middle value
    assert nominal.values == {k: v[2] for k, v in RANGES.items()}
    row = run_cases([nominal], duration_s=1.0)[0]
    assert row['conventional_collisions'] == 5 and row['proposed_collisions'] == 1
    assert row['largest_impact_reduction_pct'] == pytest.approx(61.1, abs=0.2)
    assert 'impact reduction' in summarise([row], 'grid')


def test_dask_local_cluster_gives_the_local_numbers():
    pytest.importorskip('distributed')
    cases = make_cases('monte-carlo', 4, seed=7)
    local = run_cases(cases, chunk=2, duration_s=0.5)
    remote = run_cases(cases, chunk=2, duration_s=0.5, dask='local')
    assert len(local) == len(remote) == 4
    for a, b in zip(local, remote):
        for key in a:
            same = a[key] == b[key] or (isinstance(a[key], float) and math.isnan(a[key])
                                        and math.isnan(b[key]))
            assert same, key
