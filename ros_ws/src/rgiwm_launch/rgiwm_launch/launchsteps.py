"""Steps of one graph run of the launcher's command line (rgiwm_launch.cli ``sim``, ``lab``,
``car``) kept out of it so that each reads as one call: the dry run's listing, the stop on
SIGINT/SIGTERM, the bag's run.yaml after the run. No ROS import.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Any

import yaml

__all__ = ['dry_run_lines', 'stop_on_signals', 'read_run_yaml']


def dry_run_lines(graph: Any) -> list[str]:
    """What ``--dry-run`` prints of a graph (rgiwm_launch.graph.Graph): each process (stop
    rank, driver, real-time rank, nice, command line), then the publishers of each topic."""
    lines = [f'{p.name} [{p.node}] stop rank {p.stop_rank}'
             f'{" (driver)" if p.driver else ""}'
             f'{f" rt rank {p.rt_rank}" if p.rt_rank else ""}'
             f'{f" nice {p.nice}" if p.nice else ""}: {" ".join(p.argv)}'
             for p in graph.processes]
    lines += [f'publishers {topic}: {", ".join(sorted(nodes))}'
              for topic, nodes in sorted(graph.publishers.items())]
    return lines


def stop_on_signals(stop: threading.Event, prefix: str) -> None:
    """SIGINT and SIGTERM set ``stop`` (the runner then stops the graph in order); the first
    one says so on stderr."""
    def on_signal(signum: int, _frame: Any) -> None:
        if not stop.is_set():
            print(f'{prefix}[launch] {signal.Signals(signum).name}: stopping the graph in order',
                  file=sys.stderr, flush=True)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def read_run_yaml(bag: Path) -> Any:
    """The bag's run.yaml as written by the recorder (None when there is none)."""
    run_yaml = bag / 'run.yaml'
    return yaml.safe_load(run_yaml.read_text(encoding='utf-8')) if run_yaml.is_file() else None
