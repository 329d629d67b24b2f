"""Real-time helpers for a Python thread that must answer on time beside other threads.

Two things decide when such a thread (the EtherCAT exchange, the emulated chain's serving
thread) runs: the kernel scheduler (SCHED_FIFO) and the interpreter lock. CPython lets a
waiting thread take the lock from a running one only after the switch interval (5 ms by
default), longer than one EtherCAT cycle (1 ms) or the receive timeout (0.5 ms). A process
that starts such a thread lowers the interval to :data:`RT_SWITCH_INTERVAL_S`.
"""

from __future__ import annotations

import gc
import logging
import os
import sys

log = logging.getLogger(__name__)

RT_SWITCH_INTERVAL_S = 0.0002
"""Interpreter switch interval [s] while a real-time thread runs: a fraction of the 0.5 ms
EtherCAT receive timeout, so the thread waits at most this long for the lock."""


def freeze_heap() -> None:
    """Move every object alive to the permanent generation (``gc.freeze``): call it when
    start-up is over and the loop begins.

    A full collection walks every tracked object; in a process holding the model, the
    solvers and their libraries (~130 000 objects) it holds the interpreter lock for
    85-100 ms on a 2-core x86 machine: more than twenty 250 Hz periods, and long enough for
    the EtherCAT slaves' 100 ms watchdog to drop them to SAFE-OP while the exchange thread
    waits for the lock. Frozen objects are never walked again. Only the young generations
    are collected first (a few milliseconds at most), never a full pass: the start-up
    garbage already in the old generation stays frozen with the rest (a one-time few
    hundred kB at most).
    """
    gc.collect(1)
    gc.freeze()


def prompt_lock_handoff(interval_s: float = RT_SWITCH_INTERVAL_S) -> None:
    """Lower the interpreter's switch interval to ``interval_s`` [s] (never raises it)."""
    if sys.getswitchinterval() > interval_s:
        sys.setswitchinterval(interval_s)


def set_thread_fifo(priority: int, who: str) -> bool:
    """SCHED_FIFO ``priority`` for the calling thread (0: leave it); False when refused
    (logged as a warning naming ``who`` and what grants it)."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        log.warning("%s: SCHED_FIFO %d not permitted (%s); needs CAP_SYS_NICE or LimitRTPRIO "
                    "(docs/onboard-install.md)", who, priority, exc)  # fmt: skip
        return False
    return True


def follow_fifo(native_id: int | None, who: str) -> int | None:
    """When the calling thread runs SCHED_FIFO at priority p, give the thread ``native_id``
    (``threading.Thread.native_id``) SCHED_FIFO max(1, p - 1); returns that priority, 0
    when it was refused (logged naming ``who``), None when the caller is not FIFO.

    For a helper thread whose interpreter lock a real-time loop of the same process waits
    for (a telemetry consumer): at normal priority it can be preempted by any busy process
    while it holds the lock, and the loop then waits as long as it is off its CPU. One
    below the loop: it never takes the CPU from a loop at the loop's own priority.
    """
    if native_id is None or not hasattr(os, "sched_getscheduler"):
        return None
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return None
        priority = max(1, os.sched_getparam(0).sched_priority - 1)
        os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        log.warning("%s: SCHED_FIFO for thread %d refused (%s)", who, native_id, exc)
        return 0
    return priority
