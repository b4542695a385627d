"""The closed loop of plant and controllers in one process, without ROS, over many runs at once.

One numba kernel steps every run: per control period, each wheel's 20-bit encoder readings go
through the controller kernel (rgiwm_control.law.law_step) with the reference sampled at that
instant, and the commands drive the plant kernel (rgiwm_sim.plant) for one period. It computes
exactly what the node graph computes in lockstep (same kernels, same sample alignment: the
sample at stamp k is the state at t_k and the controller's answer to the encoders at t_k), so it
serves as the in-process speed benchmark (figure 1) and as the engine of the robustness sweeps. Runs
are independent and spread over the cores (numba prange). No ROS import.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np
from numba import njit, prange

from rgiwm_common.metrics import RunMetrics, VehicleSeries, WheelSeries, compute_run_metrics
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import N_OUT, N_STATE, O_TM, O_TS_HAT, coefficients, law_step
from rgiwm_control.reference import Trajectory, interpolate
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import (B_V, P_G, S_THL, S_THM, S_TM, S_TS, S_WL, S_WM, Plant, advance,
                             encoder_pair)

__all__ = ['RunSpec', 'Traces', 'run_closed_loop', 'metrics_of']


@dataclass(frozen=True)
class RunSpec:
    """One run: the car, one controller per wheel (same parameters), one reference per wheel."""

    plant: PlantParams
    controller: ControllerParams
    references: tuple[Trajectory, ...]
    duration_s: float = 10.0


@dataclass(frozen=True)
class Traces:
    """Recorded signals, shape [run, sample, wheel] (vehicle speed: [run, sample]).

    Sample k is at stamp_ns[k] = k T, k = 0 .. n_steps (like the simulator's ground truth).
    """

    stamp_ns: np.ndarray
    torsion_angle_rad: np.ndarray
    torsional_velocity_radps: np.ndarray
    joint_torque_nm: np.ndarray
    motor_torque_nm: np.ndarray
    load_velocity_radps: np.ndarray
    reference_nm: np.ndarray
    joint_torque_estimate_nm: np.ndarray
    vehicle_speed_mps: np.ndarray


@njit(cache=True, parallel=True)
def _closed_loop(pp, eps, wheel, body, coef, lstate, ref_t, ref_v, ref_n, quantum, seeds, k0,
                 n_steps, substeps, h, period_s, out_dth, out_dw, out_ts, out_tm, out_wl, out_ref,
                 out_est, out_v):
    """The loop over runs (prange) and control periods; arrays as in Plant.kernel_arrays().

    ``k0`` is the plant's sample count at the start (the encoder noise is that of sample k0 + k).
    """
    n_sets = wheel.shape[0]
    n_wheels = wheel.shape[1]
    for s in prange(n_sets):
        o = np.empty(N_OUT)
        torque = np.empty((1, 1, n_wheels))
        q = quantum[s]
        for k in range(n_steps + 1):
            t = k * period_s
            for w in range(n_wheels):
                st = wheel[s, w]
                g = pp[s, w, P_G]
                thm_q, thl_q = encoder_pair(pp[s, w], st, q, seeds[s], w, k0 + k)
                ref = interpolate(ref_t[s, w], ref_v[s, w], ref_n[s, w], t)
                law_step(coef[s, w], lstate[s, w], thm_q, thl_q, ref, o)
                torque[0, 0, w] = o[O_TM]
                out_dth[s, k, w] = st[S_THM] - g * st[S_THL]
                out_dw[s, k, w] = st[S_WM] - g * st[S_WL]
                out_ts[s, k, w] = st[S_TS]
                out_tm[s, k, w] = st[S_TM]
                out_wl[s, k, w] = st[S_WL]
                out_ref[s, k, w] = ref
                out_est[s, k, w] = o[O_TS_HAT]
            out_v[s, k] = body[s, B_V]
            if k < n_steps:
                advance(pp[s:s + 1], eps[s:s + 1], wheel[s:s + 1], body[s:s + 1], torque, 1,
                         substeps, h)


def run_closed_loop(specs: Sequence[RunSpec], dtype: type[np.floating] = np.float64) -> Traces:
    """Simulate every run of ``specs`` (same wheel count, control period, substeps and duration).

    The controllers' control period must equal the plant's. Returns the Traces (``dtype`` for
    the recorded signals: float32 halves the memory of large sweeps).
    """
    specs = list(specs)
    if not specs:
        raise ValueError('no run')
    first = specs[0]
    n_wheels = len(first.plant.wheels)
    for spec in specs:
        if spec.controller.control_period_s != spec.plant.control_period_s:
            raise ValueError('controller and plant control periods differ')
        if len(spec.references) != len(spec.plant.wheels):
            raise ValueError(f'{len(spec.references)} references for {len(spec.plant.wheels)} '
                             'wheels')
        if spec.duration_s != first.duration_s:
            raise ValueError('all runs need the same duration')
    plant = Plant([s.plant for s in specs])      # validates shared wheel count/period/substeps
    n = len(specs)
    period_s = first.plant.control_period_s
    n_steps = int(round(first.duration_s / period_s))
    coef = np.array([[coefficients(s.controller)] * n_wheels for s in specs])
    lstate = np.zeros((n, n_wheels, N_STATE))
    n_pts = max(len(r.times_s) for s in specs for r in s.references)
    ref_t = np.zeros((n, n_wheels, n_pts))
    ref_v = np.zeros((n, n_wheels, n_pts))
    ref_n = np.zeros((n, n_wheels), dtype=np.int64)
    for i, s in enumerate(specs):
        for w, r in enumerate(s.references):
            m = len(r.times_s)
            ref_t[i, w, :m] = r.times_s
            ref_v[i, w, :m] = r.values_nm
            ref_n[i, w] = m
    shape = (n, n_steps + 1, n_wheels)
    out = {name: np.empty(shape, dtype=dtype) for name in
           ('dth', 'dw', 'ts', 'tm', 'wl', 'ref', 'est')}
    out_v = np.empty((n, n_steps + 1), dtype=dtype)
    a = plant.kernel_arrays()
    _closed_loop(a.params, a.slip_epsilon_mps, a.wheel, a.body, coef, lstate, ref_t, ref_v,
                 ref_n, a.quantum_rad, a.encoder_noise_seed, plant.step_count, n_steps,
                 a.substeps, a.step_s, a.control_period_s,
                 out['dth'], out['dw'], out['ts'], out['tm'], out['wl'], out['ref'], out['est'],
                 out_v)
    plant.count_steps(n_steps)
    period_ns = int(round(period_s * 1e9))
    return Traces(stamp_ns=np.arange(n_steps + 1, dtype=np.int64) * period_ns,
                  torsion_angle_rad=out['dth'], torsional_velocity_radps=out['dw'],
                  joint_torque_nm=out['ts'], motor_torque_nm=out['tm'],
                  load_velocity_radps=out['wl'], reference_nm=out['ref'],
                  joint_torque_estimate_nm=out['est'], vehicle_speed_mps=out_v)


def metrics_of(traces: Traces, index: int, spec: RunSpec, end_time_s: float = 10.0,
               rms_start_s: float = 2.0, window_s: float = 0.1) -> RunMetrics:
    """The run metrics of run ``index`` (rgiwm_common.metrics, the one definition)."""
    stamps = traces.stamp_ns
    wheels = []
    drive = {}
    for w, name in enumerate(spec.plant.wheel_names):
        wp = spec.plant.wheels[w]

        def f(a: np.ndarray, w: int = w) -> np.ndarray:
            return np.asarray(a[index, :, w], dtype=np.float64)

        wheels.append(WheelSeries(
            wheel=name, method=spec.controller.method, gt_stamp_ns=stamps,
            torsion_angle_rad=f(traces.torsion_angle_rad),
            torsional_velocity_radps=f(traces.torsional_velocity_radps),
            joint_torque_nm=f(traces.joint_torque_nm), motor_torque_nm=f(traces.motor_torque_nm),
            load_velocity_radps=f(traces.load_velocity_radps),
            backlash_width_rad=np.full(stamps.shape, wp.backlash_width_rad),
            cs_stamp_ns=stamps, cs_reference_nm=f(traces.reference_nm),
            cs_estimate_nm=f(traces.joint_torque_estimate_nm)))
        drive[name] = wp
    vehicle = VehicleSeries(stamps, np.asarray(traces.vehicle_speed_mps[index], dtype=np.float64))
    return compute_run_metrics(wheels, vehicle, drive, end_time_s, rms_start_s, window_s)
