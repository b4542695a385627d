"""The graph of one run, known once: processes, namespaces, files, expected publishers. No ROS.

A backend (``sim`` now; ``lab`` = CAN bridge + fake car and ``car`` = CAN bridge on a real bus
later, issue 11) is a function ``RunConfig -> Graph``. A Graph lists

- the processes in start order, each with its command line, the ROS node it runs (fully
  qualified name), its stop rank (lower ranks are stopped first) and whether its own end is the
  normal end of the run (the *driver*: the lockstep simulator);
- the expected publishers of every topic of the graph: topic -> {node: number of publishers};
  anything else publishing on one of these topics is foreign (rgiwm_launch.policy);
- the recorder: its node and the topics it must subscribe to before it counts as ready;
- the arming handshake: per controller node the topic whose subscription means "armed".

The runner (rgiwm_launch.runner) executes a Graph; nothing here starts a process.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

from rgiwm_common.contract import ENCODERS, Topic, graph_topics, recorded_topics, topic_publishers

__all__ = ['ProcessSpec', 'Graph', 'RunConfig', 'sim_graph', 'BACKENDS', 'recorder_topics',
           'SIM_NODE', 'REFERENCE_NODE', 'RECORDER_NODE', 'controller_node']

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
        (executable('rgiwm_control', 'reference_node'), '--ros-args',
         '-p', f'params_file:={run.scenario_file}', '-p', f'method:={run.method}',
         '-p', 'use_sim_time:=true'),
        REFERENCE_NODE, stop_rank=1))
    for w in wheels:
        procs.append(ProcessSpec(
            f'controller_{w}',
            (executable('rgiwm_control', 'controller_node'), '--ros-args', '-r', f'__ns:=/{w}',
             '-p', f'params_file:={run.controller_file}', '-p', f'method:={run.method}',
             # the scenario's pre_mesh namespace (rgiwm_control.premesh); the reference
             # itself comes on the topic
             '-p', f'scenario_file:={run.scenario_file}',
             '-p', 'expected_recorders:=1'),
            controller_node(w), stop_rank=2))
    procs.append(ProcessSpec(
        'sim',
        (executable('rgiwm_sim', 'sim_node'), '--ros-args',
         '-p', f'params_file:={run.plant_file}', '-p', 'mode:=lockstep',
         '-p', f'duration_s:={run.duration_s!r}', '-p', 'expected_recorders:=1'),
        SIM_NODE, stop_rank=0, driver=True, echo=('[sim]', 'error', 'Error')))
    return Graph(
        backend='sim', processes=tuple(procs), publishers=sim_publishers(wheels),
        recorder_node=RECORDER_NODE, recorder_topics=recorder_topics(wheels),
        armed_on={controller_node(w): ENCODERS.name(w) for w in wheels})


#: backend name -> graph builder. issue 11 adds 'lab' (can_bridge_node + fake car) and 'car'.
BACKENDS: dict[str, Callable[[RunConfig, Callable[[str, str], str]], Graph]] = {
    'sim': sim_graph,
}
