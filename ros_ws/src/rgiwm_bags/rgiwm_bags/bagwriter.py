"""Writing rgiwm runs as rosbag2 bags (MCAP storage) with rosbags; no ROS import.

The recorder node (:mod:`rgiwm_bags.recorder`) is a thin wrapper around this module: it hands
the serialized CDR bytes of every received message to :class:`BagWriter`, which writes them
unchanged. The bag directory holds

- ``<name>.mcap`` (rosbag2 MCAP, profile ``ros2``, one schema per type with the full message
  definition in ``ros2msg`` encoding, so rosbags, the ``mcap`` library, Foxglove and rerun
  decode the custom ``rgiwm_interfaces`` messages too),
- ``metadata.yaml`` (rosbag2 v9; written at close, or rebuilt by ``bag_reindex``),
- ``run.yaml`` (what was run: scenario, method, parameter files, git commit, wall times,
  per-topic counts) and ``params/`` (copies of the attached parameter files).

Time stamps: each message's MCAP ``log_time`` is its receive time on the recorder's wall clock
(ns since the epoch), as rosbag2 records by default; the message's own ``header.stamp``
(simulation time in the simulator) stays in the payload, and the report and the exporter use
that. Durability: every ``flush_period_s`` (0.5 s) the pending MCAP chunk is closed and the
file flushed, so a process killed hard loses at most that much (``bag_reindex`` recovers).
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import struct
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from collections.abc import Iterable, Sequence

import yaml
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from rgiwm_common.contract import (BATCHED_TOPICS, LATCHED_QOS, RECORDER_DEPTH, STREAM_QOS,
                                   WHEELS, recorded_topics)

__all__ = [
    'WHEELS', 'BagWriter', 'BagWriterError', 'TopicSpec', 'default_output_dir', 'default_topics',
    'find_msg_files', 'git_info', 'make_typestore', 'parse_topic_args', 'topic_qos',
]



class BagWriterError(Exception):
    """A bag cannot be written (bad topic list, missing message definitions, existing path)."""


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic: absolute name, ROS type (``pkg/msg/Type``), QoS of the contract.

    latched: transient-local durability (the publisher latches, depth 1); depth: history depth
    of the recorder's subscription (the recorder's ``--depth`` overrides it for the volatile
    ones; docs/topics.md asks publishers for 1000 on 1 kHz topics).
    """

    name: str
    msgtype: str
    latched: bool = False
    depth: int = RECORDER_DEPTH


def default_topics(wheels: Sequence[str] = WHEELS) -> tuple[TopicSpec, ...]:
    """What the recorder records by default: the contract's ``recorded_topics(wheels)``
    (rgiwm_common.contract), in its order."""
    return tuple(TopicSpec(name, topic.msgtype, latched=topic.qos.transient_local,
                           depth=LATCHED_QOS.depth if topic.qos.transient_local
                           else RECORDER_DEPTH)
                 for name, topic in recorded_topics(wheels))


def parse_topic_args(args: Iterable[str], latched: Iterable[str] = (),
                     known: Sequence[TopicSpec] | None = None) -> tuple[TopicSpec, ...]:
    """Topics from the command line: ``NAME`` (a topic of the contract) or ``NAME=pkg/msg/Type``.

    Names are made absolute; ``latched`` lists names recorded transient-local. Raises
    BagWriterError for an unknown name without a type or a malformed type.
    """
    table = {t.name: t for t in (known if known is not None else default_topics())}
    latched_set = {'/' + n.lstrip('/') for n in latched}
    out: list[TopicSpec] = []
    for arg in args:
        name, _, msgtype = arg.partition('=')
        name = '/' + name.strip().lstrip('/')
        if msgtype:
            parts = msgtype.strip().split('/')
            if len(parts) == 2:
                parts = [parts[0], 'msg', parts[1]]
            if len(parts) != 3 or not all(parts):
                raise BagWriterError(f'{arg}: type must be pkg/msg/Type')
            spec = TopicSpec(name, '/'.join(parts))
        elif name in table:
            spec = table[name]
        else:
            raise BagWriterError(f'{name}: not a topic of docs/topics.md; give its type as '
                                 f'{name}=pkg/msg/Type')
        if name in latched_set:
            spec = TopicSpec(spec.name, spec.msgtype, latched=True, depth=LATCHED_QOS.depth)
        out.append(spec)
    if len({t.name for t in out}) != len(out):
        raise BagWriterError('a topic is listed twice')
    return tuple(out)


def topic_qos(spec: TopicSpec) -> Qos:
    """The QoS the contract's publisher offers on this topic (stored in the bag's metadata):
    rosbags' form of the contract's LATCHED_QOS or STREAM_QOS."""
    zero = QosTime(0, 0)  # rmw's "unspecified" (the default: no deadline, no lifespan)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=LATCHED_QOS.depth if spec.latched else STREAM_QOS.depth,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if spec.latched else QosDurability.VOLATILE,
        deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def find_msg_files(package: str, prefixes: Sequence[str] | None = None) -> list[Path]:
    """The installed ``share/<package>/msg/*.msg`` of the first ament prefix that has them.

    ``prefixes`` defaults to ``$AMENT_PREFIX_PATH``. Raises BagWriterError when none has them.
    """
    if prefixes is None:
        prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes:
        files = sorted((Path(prefix) / 'share' / package / 'msg').glob('*.msg'))
        if files:
            return files
    raise BagWriterError(f'no share/{package}/msg/*.msg under AMENT_PREFIX_PATH '
                         f'({os.pathsep.join(prefixes) or "unset"}): build the workspace '
                         '(scripts/setup.sh) and source scripts/env.sh')


def make_typestore(packages: Sequence[str] = ('rgiwm_interfaces',),
                   prefixes: Sequence[str] | None = None) -> Typestore:
    """rosbags' ROS 2 Jazzy typestore plus the installed messages of ``packages``."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for package in packages:
        types: dict[str, Any] = {}
        for path in find_msg_files(package, prefixes):
            types.update(get_types_from_msg(path.read_text(encoding='utf-8'),
                                            f'{package}/msg/{path.stem}'))
        store.register(types)
    return store


def git_info(root: str | Path) -> dict[str, Any]:
    """``{'commit': sha or None, 'dirty': bool or None}`` of the checkout at ``root``."""
    def run(*args: str) -> str | None:
        try:
            res = subprocess.run(['git', '-C', str(root), *args], capture_output=True,
                                 text=True, timeout=10, check=False)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return res.stdout.strip() if res.returncode == 0 else None
    commit = run('rev-parse', 'HEAD')
    status = run('status', '--porcelain', '--untracked-files=no')
    return {'commit': commit, 'dirty': None if status is None else bool(status)}


def default_output_dir(bags_dir: str | Path, scenario: str, method: str,
                       now: _dt.datetime | None = None) -> Path:
    """``<bags_dir>/<YYYYmmdd-HHMMSS>_<scenario>_<method>`` (local time)."""
    now = now or _dt.datetime.now()
    def clean(s: str) -> str:
        return ''.join(c if c.isalnum() or c in '-.' else '-' for c in s) or 'none'
    return Path(bags_dir) / f'{now:%Y%m%d-%H%M%S}_{clean(scenario)}_{clean(method)}'


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return _dt.datetime.fromtimestamp(t, _dt.UTC).astimezone().isoformat(timespec='milliseconds')


#: Message types whose messages are batches of per-step samples (a sequence ``samples`` first).
_BATCH_TYPES = frozenset(t.msgtype for t in BATCHED_TOPICS)


def _sample_count(data: bytes | memoryview) -> int:
    """The length of the first field, a sequence, of a serialized message (CDR: a uint32
    after the 4-byte encapsulation header, whose second byte says the byte order)."""
    if len(data) < 8:
        return 0
    return struct.unpack_from('<I' if data[1] & 1 else '>I', data, 4)[0]


class BagWriter:
    """A rosbag2 MCAP bag being recorded, plus its run.yaml.

    ``write(i, log_time_ns, data)`` stores the serialized CDR bytes of topic ``topics[i]``.
    Counters: ``received[i]`` (handed to write) and ``written[i]`` (accepted by the storage);
    for a topic of batches (``samples``, the contract's BATCHED_TOPICS' types) also
    ``samples[i]``, the per-step samples the written messages hold (the sequence count after
    the CDR encapsulation header), None for the others.
    Not thread-safe: call everything from one thread.
    """

    def __init__(self, path: str | Path, topics: Sequence[TopicSpec], typestore: Typestore,
                 run_info: dict[str, Any] | None = None, attach: Sequence[str | Path] = (),
                 flush_period_s: float = 0.5) -> None:
        """Create the bag directory ``path`` (must not exist) and register every topic.

        run_info: extra keys for run.yaml (scenario, method, ...); attach: parameter files copied
        into ``params/``. Raises BagWriterError for an existing path, an unknown type or a
        missing attachment.
        """
        self.path = Path(path)
        self.topics = tuple(topics)
        self.flush_period_s = float(flush_period_s)
        if self.path.exists():
            raise BagWriterError(f'{self.path} exists already; choose another --output')
        missing = [str(a) for a in attach if not Path(a).is_file()]
        if missing:
            raise BagWriterError(f'attached parameter file not found: {", ".join(missing)}')
        for spec in self.topics:
            if spec.msgtype not in typestore.fielddefs:
                raise BagWriterError(f'{spec.name}: message type {spec.msgtype} is unknown '
                                     '(not in ROS 2 Jazzy nor in rgiwm_interfaces)')
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections = [
            self._writer.add_connection(t.name, t.msgtype, typestore=typestore,
                                        offered_qos_profiles=[topic_qos(t)])
            for t in self.topics]
        self.received = [0] * len(self.topics)
        self.written = [0] * len(self.topics)
        self.samples: list[int | None] = [0 if t.msgtype in _BATCH_TYPES else None
                                          for t in self.topics]
        self._last_flush = time.monotonic()
        self._closed = False
        params_dir = self.path / 'params'
        copied = []
        for a in attach:
            params_dir.mkdir(exist_ok=True)
            dst = params_dir / Path(a).name
            shutil.copy2(a, dst)
            copied.append({'source': str(Path(a).resolve()),
                           'copy': str(dst.relative_to(self.path))})
        self.run_info: dict[str, Any] = dict(run_info or {})
        self.run_info.setdefault('parameter_files', copied)
        self.run_info['start_wall_time'] = _iso(time.time())
        self.run_info['stop_wall_time'] = None
        self.run_info['closed_cleanly'] = False
        self._write_run_yaml()

    @property
    def mcap_path(self) -> Path:
        """The .mcap file inside the bag directory."""
        return self.path / f'{self.path.name}.mcap'

    def write(self, index: int, log_time_ns: int, data: bytes | memoryview) -> None:
        """Store one serialized message of topic ``topics[index]`` at ``log_time_ns``."""
        self.received[index] += 1
        self._writer.write(self._connections[index], log_time_ns, data)
        self.written[index] += 1
        if self.samples[index] is not None:
            self.samples[index] += _sample_count(data)

    def maybe_flush(self) -> bool:
        """Flush if the last flush is at least flush_period_s ago; True if it flushed."""
        if time.monotonic() - self._last_flush >= self.flush_period_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the pending MCAP chunk (if it holds messages) and flush the file to the OS.

        Uses rosbags' McapWriter chunking (close_chunk) so that what is on disk is a valid
        MCAP data section up to here: after a SIGKILL, ``bag_reindex`` reads it back.
        """
        self._last_flush = time.monotonic()
        storage = self._writer.storage
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()

    def counts(self) -> dict[str, dict[str, int]]:
        """Per topic name: ``{'received': n, 'written': n}``, and ``'samples': n`` for a
        topic of batches."""
        return {t.name: {'received': r, 'written': w, **({} if n is None else {'samples': n})}
                for t, r, w, n in zip(self.topics, self.received, self.written, self.samples)}

    def _write_run_yaml(self) -> None:
        info = dict(self.run_info)
        info['topics'] = {t.name: {'type': t.msgtype, 'latched': t.latched, **c}
                          for t, c in zip(self.topics, self.counts().values())}
        tmp = self.path / 'run.yaml.tmp'
        tmp.write_text(yaml.safe_dump(info, sort_keys=False), encoding='utf-8')
        tmp.replace(self.path / 'run.yaml')

    def close(self) -> None:
        """Finish the MCAP (summary, footer), write metadata.yaml and the final run.yaml."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        self.run_info['stop_wall_time'] = _iso(time.time())
        self.run_info['closed_cleanly'] = True
        self._write_run_yaml()
