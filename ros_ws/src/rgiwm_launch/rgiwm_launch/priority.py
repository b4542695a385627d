"""Real-time priorities of the graph's data path: the decision (pure) and its application.

As real rigs and ros2_control do, the real-time backends (``lab --mode realtime``, ``car``) run
their data path at SCHED_FIFO when the launcher may: layered, the fake car (the hardware's
stand-in) highest, then the CAN bridge, then the controllers, then the recorder
(``ProcessSpec.rt_rank`` 4, 3, 2, 1: a starved recorder loses samples, and batching it costs
little); the reference generator and the launcher stay at normal priority.
``ProcessSpec.rt_threads`` says which threads take the priority (below); 'dds' and
``ProcessSpec.nice`` exist for a process whose Python may lag behind (tried on the recorder: it
lost samples).

When: once the run is on (every controller armed), not at start: discovery is over by then
(Fast DDS's discovery bursts at a real-time priority stalled the loops for 100-300 ms in an
earlier attempt, docs/performance.md), and a process's start-up (imports, numba compilation)
never runs at a priority that could starve the machine.

Which threads (:func:`rt_threads`): on Linux a scheduling policy belongs to a thread (the
launcher sets it per thread id from ``/proc/<pid>/task``). 'python': every Python thread of the
process (the main loop, the bridge's receive thread, which is the watchdog's clock, the fake
car's ground-truth thread: they share the GIL, and a normal-priority thread holding the GIL
would stall the FIFO ones). 'data' (the bridge and the controllers): those and Fast DDS's
receive threads of *user data* (``dds.shm.<port>``, ``dds.udp.<port>`` with an odd RTPS port
>= 7400, :func:`is_user_data_receiver`): a sample reaches a node's Python thread through its
participant's receive thread, so with that thread at normal priority every hop of the loop
(bridge -> controller -> bridge) waited behind the FIFO threads of the other processes
(measured: 0 LATE in one run, 290-350 in the next). Fast DDS's other threads (discovery, events,
the shared-memory watchdog, the metatraffic receivers) stay normal: with every ``dds.shm.*``
thread at FIFO the bridge and the fake car once used a whole core each. 'dds': only the
user-data receivers (for a process whose Python may lag behind).

Permission (:func:`permission_from`): root or CAP_SYS_NICE allow any priority 1..99,
otherwise RLIMIT_RTPRIO (soft) is the highest allowed. When not allowed: one warning line and
the run goes on at normal priority. ``--priority none`` turns it off.

Nothing here imports ROS; :func:`plan` is the decision, tested in rgiwm_launch/test.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from collections.abc import Iterable, Sequence

__all__ = ['PRIORITY_MODES', 'DEFAULT_PRIORITY', 'FIFO_BASE', 'Permission', 'Setting',
           'permission_from', 'probe_permission', 'plan', 'rt_threads', 'is_user_data_receiver',
           'apply', 'CAP_SYS_NICE', 'THREAD_SETS']

PRIORITY_MODES = ('none', 'fifo')
#: ProcessSpec.rt_threads values (:func:`rt_threads`).
THREAD_SETS = ('python', 'data', 'dds')
#: RTPS well-known ports (DDSI-RTPS 9.6.1.1): PB + DG * domain + offset; the user-traffic
#: offsets d2 = 1 and d3 + PG * participant = 11 + 2 p are odd, the metatraffic ones even.
RTPS_PORT_BASE = 7400
#: The launcher's default (--priority), decided by measurement (docs/can.md, "The floor"): on
#: this 2-core machine the 1 kHz lab graph needs 85-97 % of the machine. At normal priority it
#: degrades gracefully (late answers, trips; every sample answered and recorded); a FIFO data
#: path holds the fake car's schedule and a sub-millisecond loop age p50 but, without headroom,
#: collapses in some runs (answers 100-400 ms late, UNANSWERED samples, samples missing from
#: the bag). Switch to 'fifo' where the data path has headroom (the car's own computer).
DEFAULT_PRIORITY = 'none'
#: SCHED_FIFO priority of rank 1 (the controllers); rank r runs at FIFO_BASE + r - 1. Low in
#: 1..99 on purpose: the kernel's own threads (migration, watchdogs at 99) stay above.
FIFO_BASE = 10
#: Linux capability number of CAP_SYS_NICE.
CAP_SYS_NICE = 23


@dataclass(frozen=True)
class Permission:
    """What this process may set: SCHED_FIFO up to ``max_fifo`` (0: not at all)."""

    max_fifo: int
    #: Why (for the one line): 'root', 'CAP_SYS_NICE', 'RLIMIT_RTPRIO 20', 'RLIMIT_RTPRIO 0 ...'.
    why: str


@dataclass(frozen=True)
class Setting:
    """What to set on one process: SCHED_FIFO at ``fifo`` (0: normal policy) and ``nice``."""

    process: str
    fifo: int = 0
    nice: int = 0
    #: one of THREAD_SETS (ProcessSpec.rt_threads; see :func:`rt_threads`).
    threads: str = 'python'


def permission_from(euid: int, cap_eff: int, rtprio_soft: int) -> Permission:
    """The permission of a process with effective uid ``euid``, effective capability mask
    ``cap_eff`` (/proc/self/status CapEff) and soft RLIMIT_RTPRIO ``rtprio_soft``
    (-1 = unlimited)."""
    if euid == 0 and cap_eff >> CAP_SYS_NICE & 1:
        return Permission(99, 'root')
    if cap_eff >> CAP_SYS_NICE & 1:
        return Permission(99, 'CAP_SYS_NICE')
    if rtprio_soft < 0:
        return Permission(99, 'RLIMIT_RTPRIO unlimited')
    return Permission(min(rtprio_soft, 99), f'RLIMIT_RTPRIO {rtprio_soft}'
                      + ('' if rtprio_soft else ', no CAP_SYS_NICE, not root'))


def probe_permission() -> Permission:
    """The launcher's own permission (children inherit it)."""
    import resource  # noqa: PLC0415 - Linux only, here only
    cap_eff = 0
    try:
        for line in open('/proc/self/status', encoding='ascii'):
            if line.startswith('CapEff:'):
                cap_eff = int(line.split()[1], 16)
    except (OSError, ValueError):
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return permission_from(
        os.geteuid(), cap_eff, -1 if soft == resource.RLIM_INFINITY else soft)


def plan(processes: Iterable, mode: str, permission: Permission) -> tuple[list[Setting], str]:
    """What to set on each process of a graph (``ProcessSpec``: ``name``, ``rt_rank``,
    ``nice``), and a warning line ('' when none).

    ``mode`` 'none': nothing. 'fifo': rank r > 0 -> SCHED_FIFO ``FIFO_BASE + r - 1``, shifted
    down together (order kept) when the permission's maximum is lower; when it is lower than
    the number of ranks, or 0, no FIFO at all, and the warning says why. ``nice`` > 0 is always
    allowed and set in 'fifo' mode.
    """
    if mode not in PRIORITY_MODES:
        raise ValueError(f'priority mode: must be one of {", ".join(PRIORITY_MODES)}, '
                         f'got {mode!r}')
    procs = list(processes)
    if mode == 'none':
        return [], ''
    ranks = sorted({p.rt_rank for p in procs if p.rt_rank > 0})
    top = FIFO_BASE + (ranks[-1] - 1 if ranks else 0)
    shift = max(0, top - permission.max_fifo)
    warning = ''
    fifo_ok = bool(ranks) and permission.max_fifo >= ranks[-1]
    if ranks and not fifo_ok:
        warning = (f'warning: real-time priority not permitted ({permission.why}): the data '
                   f'path runs at normal priority')
    out = []
    for p in procs:
        fifo = FIFO_BASE + p.rt_rank - 1 - shift if (fifo_ok and p.rt_rank > 0) else 0
        if fifo or p.nice > 0:
            out.append(Setting(p.name, fifo, max(0, p.nice), getattr(p, 'rt_threads', 'python')))
    return out, warning


def is_user_data_receiver(comm: str) -> bool:
    """Whether a thread named ``comm`` is one of Fast DDS's receive threads of user data:
    ``dds.shm.<port>`` or ``dds.udp.<port>`` (Fast DDS names a receive thread after its
    transport and port) with an odd RTPS port >= 7400 (the user-traffic ports; discovery's
    are even)."""
    kind, _, port = comm.rpartition('.')
    if kind not in ('dds.shm', 'dds.udp') or not port.isdigit():
        return False
    n = int(port)
    return n >= RTPS_PORT_BASE and n % 2 == 1


def rt_threads(threads: Sequence[tuple[int, str]], main_tid: int,
               which: str = 'python') -> list[int]:
    """Of a process's threads ``(tid, comm)``, those that take its SCHED_FIFO: ``which``
    'python': every thread named like the main thread (Python threads keep the process's
    name; Fast DDS names its own ``dds.*``); 'data': those and Fast DDS's user-data receive
    threads (:func:`is_user_data_receiver`); 'dds': only the latter."""
    if which not in THREAD_SETS:
        raise ValueError(f'rt_threads: must be one of {", ".join(THREAD_SETS)}, got {which!r}')
    main_comm = next((c for t, c in threads if t == main_tid), None)
    python = which in ('python', 'data')
    dds = which in ('data', 'dds')
    return [t for t, c in threads
            if (python and c == main_comm) or (dds and is_user_data_receiver(c))]


def _threads(pid: int) -> list[tuple[int, str]]:
    out = []
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/comm', encoding='utf-8', errors='replace') as f:
                out.append((int(tid), f.read().strip()))
        except (OSError, ValueError):
            pass
    return out


def apply(setting: Setting, pid: int) -> str:
    """Set ``setting`` on the threads of process ``pid``; one line saying what was done (or
    what failed: the run goes on)."""
    threads = _threads(pid)
    done_fifo = done_nice = 0
    errors = []
    targets = rt_threads(threads, pid, setting.threads) if setting.fifo else []
    for tid in targets:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(setting.fifo))
            done_fifo += 1
        except OSError as err:
            errors.append(f'{tid}: {err.strerror}')
    if setting.nice:
        for tid, _ in threads:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, setting.nice)
                done_nice += 1
            except OSError as err:
                errors.append(f'{tid}: {err.strerror}')
    parts = []
    if setting.fifo:
        parts.append(f'SCHED_FIFO {setting.fifo} on {done_fifo} of {len(threads)} threads'
                     + {'python': ' (Python)', 'data': ' (Python, DDS data receive)',
                        'dds': ' (DDS data receive only)'}[setting.threads])
    if setting.nice:
        parts.append(f'nice {setting.nice} on {done_nice} threads')
    text = f'{setting.process} ' + ', '.join(parts)
    if errors:
        text += f' (failed: {"; ".join(errors[:3])}{"..." if len(errors) > 3 else ""})'
    return text
