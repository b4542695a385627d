"""The graph of one run, known once: processes, namespaces, files, expected publishers. No ROS.

A backend (``sim`` now; ``lab`` = CAN bridge + fake car and ``car`` = CAN bridge on a real bus
on the CAN path) is a function ``RunConfig -> Graph``. A Graph lists

- the processes in start order, each with its command line, the ROS node it runs (fully
  qualified name), its stop rank (lower ranks are stopped first) and whether its own end is the
  normal end of the run (the *driver*: the lockstep simulator);
- the expected publishers of every topic of the graph: topic -> {node: number of publishers};
  anything else publishing on one of these topics is foreign (rgiwm_launch.policy);
- the recorder: its node and the topics it must subscribe to before it counts as ready;
- the arming handshake: per controller node the topic whose subscription means "armed".

Files reach the nodes as plain command-line arguments before ``--ros-args`` (``--params-file
PATH``, ``--scenario-file PATH``; the lab car's and the recorder's own arguments), never as
``-p name:=PATH``: rcl parses a ``-p`` value as YAML, which cuts a path at `` #`` and changes
one with ``: `` or quotes, so a node would silently read another file. An argument reaches the
node byte for byte (execve); no quoting, no file of our own to write.

The runner (rgiwm_launch.runner) executes a Graph; nothing here starts a process.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable, Mapping

from rgiwm_common.contract import (CAN_BRIDGE_DIAGNOSTICS, CLOCK, CONTROLLER_STATE,
                                   EMERGENCY_STOP, ENCODERS, FAKE_CAR_DIAGNOSTICS,
                                   GEAR_COLLISIONS, GROUND_TRUTH, MOTOR_TORQUE_COMMAND,
                                   SIM_DIAGNOSTICS, TORQUE_REFERENCE, VEHICLE_VELOCITY, Topic,
                                   encoder_subscribers_expected,
                                   graph_topics, recorded_topics, topic_publishers)

__all__ = ['ProcessSpec', 'Graph', 'RunConfig', 'sim_graph', 'BACKENDS', 'recorder_topics',
           'SIM_NODE', 'REFERENCE_NODE', 'RECORDER_NODE', 'controller_node', 'CanConfig',
           'lab_graph', 'car_graph', 'can_topics', 'can_publishers', 'bridge_params_text',
           'fake_car_params_text', 'CAN_BRIDGE_NODE', 'FAKE_CAR_NODE']

SIM_NODE = '/rgiwm_sim'
REFERENCE_NODE = '/rgiwm_reference'
RECORDER_NODE = '/recorder'


def controller_node(wheel: str) -> str:
    """Fully qualified name of the controller of ``wheel`` (node rgiwm_controller in /<wheel>)."""
    return f'/{wheel}/rgiwm_controller'


#: The simulator graph's node of each publishing node kind of the contract (Topic.publishers),
#: by wheel (None for a global topic).
SIM_NODES: dict[str, Callable[[str | None], str]] = {
    'sim': lambda wheel: SIM_NODE,
    'controller': lambda wheel: controller_node(str(wheel)),
    'reference': lambda wheel: REFERENCE_NODE,
}


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the graph."""

    #: Short name used in messages and for the log file (``<name>.log``).
    name: str
    argv: tuple[str, ...]
    #: The ROS node it runs (fully qualified).
    node: str
    #: Stop order: every process of rank r gets SIGINT and is waited for before rank r + 1.
    stop_rank: int
    #: Its normal end (exit 0) ends the run; any other process ending first is a failure.
    driver: bool = False
    #: Substrings: output lines containing one are echoed to the launcher's stderr (progress).
    echo: tuple[str, ...] = ()
    #: Seconds to wait for it after SIGINT before SIGKILL.
    stop_timeout_s: float = 15.0
    #: Real-time layer of the data path (rgiwm_launch.priority): 0 = normal priority; the
    #: higher, the higher its SCHED_FIFO priority once the run is on (real-time backends only).
    rt_rank: int = 0
    #: Nice value set with the real-time priorities (0 = unchanged).
    nice: int = 0
    #: Which of its threads take the rt_rank (rgiwm_launch.priority.rt_threads): 'python' (its
    #: Python threads), 'data' (and Fast DDS's user-data receive threads: the nodes that
    #: receive the loop's samples, the bridge and the controllers) or 'dds' (only those).
    rt_threads: str = 'python'


@dataclass(frozen=True)
class Graph:
    """Everything the runner needs to start, watch and stop one run."""

    backend: str
    processes: tuple[ProcessSpec, ...]
    #: topic -> {node: publishers that node is expected to have on it}.
    publishers: Mapping[str, Mapping[str, int]]
    recorder_node: str
    #: Topics on which the recorder node must have a subscription before the rest starts.
    recorder_topics: tuple[str, ...]
    #: controller node -> topic it subscribes to once armed (the arming handshake).
    armed_on: Mapping[str, str] = field(default_factory=dict)
    #: Graphs without a driver (the car): the run's normal end, s of wall time after every
    #: controller armed; None = the driver's end.
    run_for_s: float | None = None

    def process(self, name: str) -> ProcessSpec:
        """The process called ``name``."""
        for p in self.processes:
            if p.name == name:
                return p
        raise KeyError(name)


@dataclass(frozen=True)
class RunConfig:
    """One run of one method: the files (already checked against each other), the bag."""

    method: str
    scenario_file: Path
    plant_file: Path
    controller_file: Path
    duration_s: float
    scenario_name: str
    wheels: tuple[str, ...]
    bag: Path


def recorder_topics(wheels: tuple[str, ...]) -> tuple[str, ...]:
    """The topics the recorder records by default (rgiwm_common.contract.recorded_topics, what
    rgiwm_bags.bagwriter.default_topics gives the recorder)."""
    return tuple(name for name, _ in recorded_topics(wheels))


def expected_publishers(hardware: str, nodes: Mapping[str, Callable[[str | None], str]],
                        wheels: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """topic -> {node: 1} for every topic of a graph whose hardware side is ``hardware``: the
    contract's publishers of each topic (rgiwm_common.contract.topic_publishers), each node kind
    mapped to its node by ``nodes[kind](wheel)``."""
    table: dict[str, dict[str, int]] = {}
    topics: tuple[Topic, ...] = graph_topics(hardware)
    for topic in topics:
        for w in (wheels if topic.per_wheel else (None,)):
            table[topic.name(w)] = {nodes[kind](w): 1
                                    for kind in topic_publishers(topic, hardware)}
    return table


def sim_publishers(wheels: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """Expected publishers of the simulator graph (docs/topics.md, from the contract)."""
    return expected_publishers('sim', SIM_NODES, wheels)


def sim_graph(run: RunConfig, executable: Callable[[str, str], str]) -> Graph:
    """The lockstep simulator graph of docs/architecture.md for ``run``.

    ``executable(package, name)`` gives the path of an installed entry point. Start order:
    recorder (the runner waits for its subscriptions), reference generator, one controller per
    wheel, simulator (it waits for the controllers' and the recorder's subscriptions, the
    controllers arm once it and the recorder listen). Stop order: the simulator (the driver,
    normally already ended), the reference generator, the controllers (each sends its last
    zero-torque command, which the recorder still hears), the recorder last (it drains and
    closes the bag after the last sample).
    """
    wheels = run.wheels
    files = (str(run.scenario_file), str(run.plant_file), str(run.controller_file))
    procs = [ProcessSpec(
        'recorder',
        (executable('rgiwm_bags', 'recorder'), '--output', str(run.bag),
         '--scenario', run.scenario_name, '--method', run.method, '--node-name', 'recorder',
         '--wheels', *wheels, '--attach', *files),
        RECORDER_NODE, stop_rank=3, echo=('recorder: closed', 'error', 'Error'),
        stop_timeout_s=30.0)]
    procs.append(ProcessSpec(
        'reference',
        (executable('rgiwm_control', 'reference_node'), '--params-file', str(run.scenario_file),
         '--ros-args', '-p', f'method:={run.method}', '-p', 'use_sim_time:=true'),
        REFERENCE_NODE, stop_rank=1))
    for w in wheels:
        procs.append(ProcessSpec(
            f'controller_{w}',
            (executable('rgiwm_control', 'controller_node'),
             '--params-file', str(run.controller_file),
             # the scenario's pre_mesh namespace (rgiwm_control.premesh); the reference
             # itself comes on the topic
             '--scenario-file', str(run.scenario_file),
             '--ros-args', '-r', f'__ns:=/{w}', '-p', f'method:={run.method}',
             '-p', 'expected_recorders:=1'),
            controller_node(w), stop_rank=2))
    procs.append(ProcessSpec(
        'sim',
        (executable('rgiwm_sim', 'sim_node'), '--params-file', str(run.plant_file), '--ros-args',
         '-p', 'mode:=lockstep',
         '-p', f'duration_s:={run.duration_s!r}', '-p', 'expected_recorders:=1'),
        SIM_NODE, stop_rank=0, driver=True, echo=('[sim]', 'error', 'Error')))
    return Graph(
        backend='sim', processes=tuple(procs), publishers=sim_publishers(wheels),
        recorder_node=RECORDER_NODE, recorder_topics=recorder_topics(wheels),
        armed_on={controller_node(w): ENCODERS.name(w) for w in wheels})


# -- the CAN path: lab = CAN bridge + fake car, car = CAN bridge on a real bus ------
CAN_BRIDGE_NODE = '/can_bridge'
FAKE_CAR_NODE = '/fake_car'


@dataclass(frozen=True)
class CanConfig:
    """The CAN side of a ``lab`` or ``car`` run.

    ``bridge_params``/``car_params``: the parameter files the launcher wrote for this run
    (:func:`bridge_params_text`, :func:`fake_car_params_text`); ``mode``: lockstep or realtime
    (lab); ``encoder_wait_s``: car only, how long the bridge waits for every wheel's encoder
    samples after opening the bus before it refuses to start (exit 2).
    """

    bridge_params: Path
    car_params: Path | None = None
    mode: str = 'lockstep'
    interface: str = 'udp_multicast'
    channel: str = '239.74.163.2'


def can_topics(wheels: tuple[str, ...], ground_truth: bool) -> tuple[str, ...]:
    """What the recorder records on the CAN path, as recorder ``--topics`` arguments
    (``NAME=TYPE``): the simulator's topics without /clock and /sim/diagnostics, plus the
    bridge's diagnostics, and in the lab the fake car's ground truth and diagnostics."""
    per_wheel = [ENCODERS, MOTOR_TORQUE_COMMAND, CONTROLLER_STATE, TORQUE_REFERENCE]
    if ground_truth:
        per_wheel.insert(2, GROUND_TRUTH)
    out = [f'{t.name(w)}={t.msgtype}' for w in wheels for t in per_wheel]
    glob = [CAN_BRIDGE_DIAGNOSTICS, EMERGENCY_STOP]
    if ground_truth:
        glob = [VEHICLE_VELOCITY, GEAR_COLLISIONS, CAN_BRIDGE_DIAGNOSTICS, FAKE_CAR_DIAGNOSTICS,
                EMERGENCY_STOP]
    out += [f'{t.name()}={t.msgtype}' for t in glob]
    return tuple(out)


def can_publishers(wheels: tuple[str, ...], lab: bool) -> dict[str, dict[str, int]]:
    """Expected publishers of the lab / car graph (docs/topics.md)."""
    table: dict[str, dict[str, int]] = {}
    for w in wheels:
        table[ENCODERS.name(w)] = {CAN_BRIDGE_NODE: 1}
        table[MOTOR_TORQUE_COMMAND.name(w)] = {controller_node(w): 1}
        table[CONTROLLER_STATE.name(w)] = {controller_node(w): 1}
        table[TORQUE_REFERENCE.name(w)] = {REFERENCE_NODE: 1}
        # the lab's ground truth comes from the fake car; on the car none may exist
        table[GROUND_TRUTH.name(w)] = {FAKE_CAR_NODE: 1} if lab else {}
    table[CAN_BRIDGE_DIAGNOSTICS.name()] = {CAN_BRIDGE_NODE: 1}
    for topic in (VEHICLE_VELOCITY, GEAR_COLLISIONS, FAKE_CAR_DIAGNOSTICS):
        if lab:
            table[topic.name()] = {FAKE_CAR_NODE: 1}
        elif topic is not FAKE_CAR_DIAGNOSTICS:
            table[topic.name()] = {}
    # The simulator's own topics must stay silent: a simulator on this domain is foreign.
    for topic in (CLOCK, SIM_DIAGNOSTICS):
        table[topic.name()] = {}
    return table


def _can_graph(run: RunConfig, executable: Callable[[str, str], str], can: CanConfig,
               lab: bool) -> Graph:
    """The CAN path's graph (see :func:`lab_graph`, :func:`car_graph`)."""
    wheels = run.wheels
    files = (str(run.scenario_file), str(run.plant_file), str(run.controller_file),
             str(can.bridge_params)) + ((str(can.car_params),) if can.car_params else ())
    topics = can_topics(wheels, ground_truth=lab)
    # Real-time priorities (rgiwm_launch.priority) on the real-time paths only: fake car 4,
    # bridge 3, controllers 2, the recorder 1: a busy data path must never starve it (at nice
    # 5 with only its DDS reception real-time, 8,194 of 10,000 encoder samples of a run were
    # missing from the bag); batching, it costs ~0.2 s of CPU per 10 s run.
    realtime = can.mode == 'realtime' or not lab
    rank = (lambda r: r) if realtime else (lambda r: 0)
    latched = [t.partition('=')[0] for t in topics if '/torque_reference=' in t]
    procs = [ProcessSpec(
        'recorder',
        (executable('rgiwm_bags', 'recorder'), '--output', str(run.bag),
         '--scenario', run.scenario_name, '--method', run.method, '--node-name', 'recorder',
         '--wheels', *wheels, '--topics', *topics, '--latched', *latched, '--attach', *files),
        RECORDER_NODE, stop_rank=4, echo=('recorder: closed', 'error', 'Error'),
        stop_timeout_s=30.0, rt_rank=rank(1))]
    # The car's stop begins with the bridge (rank 0): zero torque with Enable = 0 from its
    # signal on, before anything else stops; stopped after the controllers, the bridge had kept
    # passing their torque while the reference and the controllers stopped (329 enabled frames
    # in the 658 ms after a Ctrl-C). The lab keeps the bridge after the controllers: its fake
    # car (rank 0, the driver) stops first, and with it the torque.
    procs.append(ProcessSpec(
        'can_bridge',
        (executable('rgiwm_can_bridge', 'can_bridge_node'), '--params-file',
         str(can.bridge_params)),
        CAN_BRIDGE_NODE, stop_rank=3 if lab else 0, echo=('error', 'Error', 'refus'),
        rt_rank=rank(3), rt_threads='data'))
    # Lab: the reference's time is the plant's virtual time (use_sim_time without a /clock:
    # t = 0, the stamp of sample 0). Car: wall time, like the bridge's stamps there.
    procs.append(ProcessSpec(
        'reference',
        (executable('rgiwm_control', 'reference_node'), '--params-file', str(run.scenario_file),
         '--ros-args', '-p', f'method:={run.method}',
         '-p', f'use_sim_time:={"true" if lab else "false"}'),
        REFERENCE_NODE, stop_rank=1))
    for w in wheels:
        procs.append(ProcessSpec(
            f'controller_{w}',
            (executable('rgiwm_control', 'controller_node'),
             '--params-file', str(run.controller_file),
             # the scenario's pre_mesh namespace, as in the simulator's graph
             '--scenario-file', str(run.scenario_file),
             '--ros-args', '-r', f'__ns:=/{w}', '-p', f'method:={run.method}',
             '-p', 'expected_recorders:=1'),
            controller_node(w), stop_rank=2, rt_rank=rank(2), rt_threads='data'))
    if lab:
        assert can.car_params is not None
        procs.append(ProcessSpec(
            'fake_car',
            (executable('rgiwm_lab', 'lab_car'), '--params-file', str(can.car_params),
             '--plant', str(run.plant_file), '--mode', can.mode,
             '--duration-s', repr(run.duration_s), '--expected-recorders', '1'),
            FAKE_CAR_NODE, stop_rank=0, driver=True, echo=('fake_car:', 'error:', 'Error'),
            rt_rank=rank(4)))
    return Graph(
        backend='lab' if lab else 'car', processes=tuple(procs),
        publishers=can_publishers(wheels, lab), recorder_node=RECORDER_NODE,
        recorder_topics=tuple(t.partition('=')[0] for t in topics),
        armed_on={controller_node(w): ENCODERS.name(w) for w in wheels},
        run_for_s=None if lab else run.duration_s)


def lab_graph(run: RunConfig, executable: Callable[[str, str], str], can: CanConfig) -> Graph:
    """The lab: CAN bridge + fake car (rgiwm_lab.lab_car) on a lab bus.

    Start order: recorder (waited for), CAN bridge, reference generator, controllers, fake car
    (the driver: it waits until the controllers are armed and the recorder listens, then opens
    the run with sample 0; its normal end is the run's). Stop order: fake car, reference,
    controllers (their last zero-torque command), CAN bridge (its zero-torque frames are the
    last on the bus, then its final diagnostics), recorder (closes the bag after all that).
    """
    return _can_graph(run, executable, can, lab=True)


def car_graph(run: RunConfig, executable: Callable[[str, str], str], can: CanConfig) -> Graph:
    """The car: the CAN bridge on a real bus; no fake car, no ground truth.

    The bridge subscribes to the torque commands only after it has seen encoder samples of
    every wheel (``encoders_before_commands_s``; none within that time: it exits 2), and a
    controller arms only once the hardware side listens to its commands: so no controller is
    armed before the encoders are seen. The run ends ``duration_s`` (wall) after every
    controller armed, or on SIGINT/SIGTERM. Stop order: the CAN bridge first (from its signal
    on every torque frame is zero with Enable = 0; its last frames are zero torque, then its
    final diagnostics), then the reference, the controllers (their last zero-torque command
    reaches only the recorder), the recorder last.
    """
    return _can_graph(run, executable, can, lab=False)


def bridge_params_text(template: Mapping, interface: str, channel: str, mode: str,
                       lab: bool, period_s: float, encoder_wait_s: float) -> dict:
    """The bridge's parameter file of a run: the package's file (``template``, as read) with
    the bus, the time source (docs/can.md, "Time") and the start-up wait of this run."""
    doc = copy.deepcopy(dict(template))
    p = doc['can_bridge']['ros__parameters']
    p['bus'] = {'interface': interface, 'channel': channel,
                'bitrate': p.get('bus', {}).get('bitrate', 0) if interface == 'socketcan' else 0}
    ts = dict(p.get('time_source') or {})
    ts.update({'mode': mode if lab else 'realtime', 'stamp_epoch': 'zero' if lab else 'wall',
               'sample_period_s': period_s})
    p['time_source'] = ts
    p['encoders_before_commands_s'] = 0.0 if lab else encoder_wait_s
    if lab and mode == 'lockstep':
        # In virtual time every answer is proof of a live stream (no sample comes before it),
        # and the simulator applies the controller's first answer: with the car's 10, the
        # first 10 periods would run at zero torque while the controller's observer assumes
        # its torque acts (docs/can.md, "Lockstep").
        p.setdefault('safety', {})['recovery_good_commands_n'] = 1
        # no sample before the controller and the recorder can both receive it
        p['time_source']['lockstep_encoder_subscribers'] = encoder_subscribers_expected(1)
    return doc


def fake_car_params_text(template: Mapping, interface: str, channel: str,
                         period_s: float) -> dict:
    """The fake car's parameter file of a lab run (bus and period of this run)."""
    doc = copy.deepcopy(dict(template))
    p = doc['fake_car']['ros__parameters']
    p['bus'] = {'interface': interface, 'channel': channel, 'bitrate': 0}
    p['period_s'] = period_s
    return doc


#: backend name -> graph builder (``lab`` and ``car`` take a CanConfig as a third argument).
BACKENDS: dict[str, Callable[..., Graph]] = {
    'sim': sim_graph,
    'lab': lab_graph,
    'car': car_graph,
}
