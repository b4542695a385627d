"""A first run on a fresh clone: nothing compiles, allocates or waits for the first time after
the controllers armed. The experiment scenario (pre-meshing, then the ramps from ~0.645 s)
through the node graph, both methods at once, with an empty numba cache (NUMBA_CACHE_DIR: the
kernels are ``cache=True``, normally cached next to their sources) and one core kept busy; the
run must pass, and no sample of any node may take more than 2 ms of its thread's CPU time
(the compute time per sample in the recorded diagnostics, rgiwm_common.computetime: CPU time,
so a loaded machine does not make it fail; a numba compile is 0.5-3 s of CPU)."""

from __future__ import annotations

import subprocess
import sys

from rgiwm_bags.computetime import compute_time_lines, read_compute_times
from rgiwm_nodetest import ROOT, Processes, descendants, end_pids

CONFIG = ROOT / 'ros_ws' / 'src'
SCENARIO = CONFIG / 'rgiwm_control' / 'config' / 'experiment.yaml'
PLANT = CONFIG / 'rgiwm_sim' / 'config' / 'plant_experiment.yaml'
#: Past the ramp start (pre-meshing detected at ~0.145 s, hold 0.5 s).
DURATION_S = '0.8'
RAMP_START_S = 0.645
#: The largest CPU time a sample may take [µs].
LIMIT_US = 2000.0
METHODS = {'conventional': 48, 'proposed': 49}   # ROS domain of each graph


def test_first_run_with_an_empty_numba_cache_has_no_slow_sample_after_arming(tmp_path):
    cache = tmp_path / 'numba-cache'
    cache.mkdir()
    procs = Processes()
    busy = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    jobs, left = {}, {}
    try:
        for method, domain in METHODS.items():
            jobs[method] = procs.start([
                'env', 'RGIWM_IN_NETNS=1', f'NUMBA_CACHE_DIR={cache}', 'rgiwm_launch', 'sim',
                '--method', method, '--bag', tmp_path / method, '--log-dir',
                tmp_path / f'logs_{method}', '--scenario', SCENARIO, '--plant', PLANT,
                '--duration', DURATION_S, '--domain-id', str(domain)])
        ends = {}
        for method, job in jobs.items():
            try:
                job.wait(timeout=400.0)
            except subprocess.TimeoutExpired:
                left.update(descendants(job.pid))
            ends[method] = procs.stop(job, timeout_s=30.0)
    finally:
        busy.kill()
        busy.wait()
        procs.stop_all()
        end_pids(left)
    for method, end in ends.items():
        assert end.returncode == 0, f'{method}: {end.stderr[-3000:]}'
    # the kernels were compiled into the empty cache during this run (it was really cold)
    assert any(cache.rglob('*.nbi'))
    for method in METHODS:
        times = read_compute_times(tmp_path / method)
        assert set(times) == {'rgiwm_sim/compute', 'rgiwm_controller/rear_left',
                              'rgiwm_controller/rear_right'}, times
        steps = round(float(DURATION_S) * 1000)
        for status, t in times.items():
            # every sample measured: the controllers answer steps 0..n-1, the simulator
            # publishes steps 0..n
            assert t.samples in (steps, steps + 1), (method, t)
            assert t.worst_us <= LIMIT_US, (
                f'{method}: {status}: a sample took {t.worst_us / 1e3:.1f} ms of CPU at '
                f'{t.worst_stamp_s:.3f} s (ramp start {RAMP_START_S} s); '
                + '; '.join(compute_time_lines(tmp_path / method)))
        # the report's line names every node
        line, = compute_time_lines(tmp_path / method)
        print(f'{method}: {line.strip()}')
        assert all(status in line for status in times), line

