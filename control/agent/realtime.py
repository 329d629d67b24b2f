"""Optional real-time settings for the onboard loop: SCHED_FIFO, CPU affinity, the GC.

Each setting is tried on its own; what the OS refuses is reported in plain words (which
setting, why, and how to allow it) instead of failing the run, unless ``strict`` is set.

* ``priority`` 1..99: ``sched_setscheduler(SCHED_FIFO)`` for this process. Needs
  CAP_SYS_NICE or an ``rtprio`` limit (``ulimit -r``, /etc/security/limits.conf, or
  ``LimitRTPRIO=`` in the systemd unit).
* ``cpus``: ``sched_setaffinity`` to these CPUs (e.g. the core isolated with ``isolcpus``).
* ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``, so that no page
  the loop has touched is ever paged out (a major fault holds a tick for milliseconds on the
  Atom's disk). ``MCL_ONFAULT`` locks pages as they are used instead of faulting in every
  mapped page of the libraries at once (here: 13 ms and the resident 230 MB, against 160 ms
  and 600 MB without it; kernels before 4.4 lack it and get the latter). Needs CAP_IPC_LOCK
  or an unlimited ``memlock`` limit (``LimitMEMLOCK=infinity`` in the systemd unit, ``ulimit
  -l unlimited``): with a finite limit and no capability, a locked process whose heap later
  grows past it fails to allocate, so it is refused up front. Lock before any bus or thread
  runs (:func:`lock_memory`): the call holds the whole process meanwhile.
* ``gc``: ``"freeze"`` (the default) moves everything allocated at start-up to the
  permanent generation (``gc.freeze``) so collections stay short: without it a full
  collection walks the ~130 000 objects of the model, the solvers and the libraries and
  holds the loop for 85-100 ms on a 2-core x86 machine, a DEADLINE fault at 250 Hz;
  ``"default"`` leaves the collector alone;
  ``"off"`` also disables automatic collection while the loop runs (the loop then calls
  :meth:`GcControl.collect_young` in its slack, once per base tick).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import functools
import gc
import logging
import os
import resource
from dataclasses import dataclass, field

from youbot_hil.common.errors import ConfigError, ControlError
from youbot_hil.common.schema import Key, Problems, Section
from youbot_hil.common.threads import freeze_heap

log = logging.getLogger(__name__)

GC_MODES = ("default", "freeze", "off")
MAX_CPU = 16383  # Linux: NR_CPUS is at most 8192

SECTION = Section(
    "realtime",
    (
        Key("priority", "int", 0, "", 0, 98,
            doc="SCHED_FIFO priority of the agent's loop (0: normal; 99 is the kernel's)"),
        Key("cpus", "ints", [], "", 0, MAX_CPU, max_length=64,
            doc="CPU affinity (e.g. the core isolated with isolcpus); [] leaves it"),
        Key("lock_memory", "bool", False,
            doc="mlockall the agent's memory (needs CAP_IPC_LOCK or memlock unlimited)"),
        Key("gc", "choice", "freeze", choices=GC_MODES, doc="garbage collector during the loop"),
        Key("strict", "bool", False, doc="refuse to start when a setting is not permitted"),
    ),
    doc="the agent's real-time settings (control/agent/realtime.py)",
)  # fmt: skip
"""The ``[realtime]`` table."""


class RealtimeError(ControlError):
    """A real-time setting was refused and ``strict`` was asked for."""


@dataclass(frozen=True)
class RealtimeSettings:
    """What to ask of the OS (see the module docstring). The defaults ask for nothing that
    needs a permission; only the collector is tamed (``gc = "freeze"``)."""

    priority: int = 0
    cpus: tuple[int, ...] = ()
    gc: str = "freeze"
    strict: bool = False
    lock_memory: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.priority, bool) or not 0 <= self.priority <= 98:
            raise ConfigError(f"realtime priority {self.priority!r}: 0 (off) or 1..98")
        if any(isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= MAX_CPU
               for c in self.cpus):  # fmt: skip
            raise ConfigError(f"realtime cpus {self.cpus!r}: CPU numbers 0..{MAX_CPU}")
        if self.gc not in GC_MODES:
            raise ConfigError(f"realtime gc {self.gc!r}: one of {GC_MODES}")
        if not isinstance(self.lock_memory, bool):
            raise ConfigError(f"realtime lock_memory {self.lock_memory!r}: true or false")

    @classmethod
    def checked(cls, table: object, problems: Problems) -> RealtimeSettings | None:
        """The settings of a ``[realtime]`` table, or None with every problem recorded."""
        values = SECTION.check(table, problems)
        if values is None:
            return None
        try:
            return cls(**values)
        except ConfigError as exc:  # pragma: no cover - the schema is the stricter check
            problems.add(f"[realtime] {exc}")
            return None

    @property
    def requested(self) -> bool:
        """True when anything beyond the defaults is asked for."""
        return self.priority > 0 or bool(self.cpus) or self.lock_memory or self.gc != "default"


@dataclass
class RealtimeReport:
    """What was applied and what was refused (with the reason and the fix)."""

    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """Human-readable lines."""
        return [f"realtime: {a}" for a in self.applied] + [
            f"realtime: NOT applied: {r}" for r in self.refused
        ]


def _priority(settings: RealtimeSettings, report: RealtimeReport) -> None:
    if settings.priority <= 0:
        return
    if not hasattr(os, "sched_setscheduler"):
        report.refused.append("SCHED_FIFO: not available on this platform")
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
    except PermissionError:
        report.refused.append(
            f"SCHED_FIFO priority {settings.priority}: not permitted (needs CAP_SYS_NICE or "
            "an rtprio limit: `ulimit -r`, limits.conf, or LimitRTPRIO= in the systemd unit)"
        )
    except OSError as exc:
        report.refused.append(f"SCHED_FIFO priority {settings.priority}: {exc}")
    else:
        report.applied.append(f"SCHED_FIFO priority {settings.priority}")


def _affinity(settings: RealtimeSettings, report: RealtimeReport) -> None:
    if not settings.cpus:
        return
    if not hasattr(os, "sched_setaffinity"):
        report.refused.append("CPU affinity: not available on this platform")
        return
    try:
        os.sched_setaffinity(0, set(settings.cpus))
    except (OSError, ValueError) as exc:
        have = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        report.refused.append(f"CPU affinity {list(settings.cpus)}: {exc} (allowed: {have})")
    else:
        report.applied.append(f"CPU affinity {list(settings.cpus)}")


_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4  # <sys/mman.h> on Linux


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """libc, looked up once (find_library runs ``ldconfig -p``: tens of ms)."""
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True) if name else None
    except OSError:  # pragma: no cover - every Linux has a libc
        return None


def _memlock_limit_problem() -> str | None:
    """Why locking everything would be unsafe here, or None: a finite ``memlock`` limit
    binds a process without CAP_IPC_LOCK (root is taken to have it)."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY or os.geteuid() == 0:
        return None
    return (
        f"the memlock limit is {soft // 1024} KiB: a locked process whose heap grows past "
        "it fails to allocate (LimitMEMLOCK=infinity in the systemd unit, `ulimit -l "
        "unlimited`, or CAP_IPC_LOCK)"
    )


def lock_memory(settings: RealtimeSettings) -> RealtimeReport:
    """The ``lock_memory`` step alone, for a caller to take before its transports and
    threads start (a device watchdog must not see the process held); pass the result to
    :func:`apply_realtime` as ``early``. Nothing is done when the setting is off."""
    report = RealtimeReport()
    _lock_memory(settings, report)
    return report


_LOCKED = "locked memory (mlockall of current and future pages, as they are used)"
_LOCKED_ALL = "locked memory (mlockall of current and future pages; every mapped page)"


def _lock_memory(settings: RealtimeSettings, report: RealtimeReport) -> bool:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT); True when applied."""
    if not settings.lock_memory:
        return False
    libc = _libc() if hasattr(resource, "RLIMIT_MEMLOCK") else None
    if libc is None or not hasattr(libc, "mlockall"):
        report.refused.append("locked memory: mlockall is not available on this platform")
        return False
    problem = _memlock_limit_problem()
    if problem is not None:
        report.refused.append(f"locked memory: {problem}")
        return False
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
        report.applied.append(_LOCKED)
        return True
    err = ctypes.get_errno()
    if err == errno.EINVAL and libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:  # < 4.4
        report.applied.append(_LOCKED_ALL)
        return True
    err = ctypes.get_errno() if err == errno.EINVAL else err
    report.refused.append(f"locked memory: mlockall failed: {os.strerror(err)}")
    return False


def _unlock_memory() -> None:
    libc = _libc()
    if libc is not None and hasattr(libc, "munlockall"):
        libc.munlockall()


class GcControl:
    """The garbage-collector part of the settings, undone by :meth:`restore`."""

    def __init__(self, mode: str) -> None:
        if mode not in GC_MODES:
            raise ConfigError(f"realtime gc {mode!r}: one of {GC_MODES}")
        self.mode = mode
        self._was_enabled = gc.isenabled()
        self.locked = False
        """The process's memory was locked at the start (:func:`apply_realtime`); restore
        unlocks it."""

    def start(self, report: RealtimeReport) -> None:
        """Apply the mode at the start of the loop."""
        if self.mode == "default":
            return
        freeze_heap()
        report.applied.append("gc.freeze() after start-up")
        if self.mode == "off":
            gc.disable()
            report.applied.append("automatic GC off during the loop (young gen in slack)")

    def collect_young(self) -> None:
        """Collect generation 0 when automatic collection is off (call it in slack)."""
        if self.mode == "off":
            gc.collect(0)

    def restore(self) -> None:
        """Undo: unlock the memory locked at the start, re-enable automatic collection if
        it was on, unfreeze."""
        if self.locked:
            _unlock_memory()
            self.locked = False
        if self.mode == "default":
            return
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()


def apply_realtime(
    settings: RealtimeSettings, early: RealtimeReport | None = None
) -> tuple[RealtimeReport, GcControl]:
    """Apply the settings to this process; returns the report and the GC control.

    ``early``: the report of :func:`lock_memory`, taken before the transports started
    (the memory is then not locked again); None: the memory is locked here.

    Raises:
        RealtimeError: something was refused and ``settings.strict`` is set.
    """
    report = RealtimeReport()
    _priority(settings, report)
    _affinity(settings, report)
    gc_control = GcControl(settings.gc)
    gc_control.start(report)
    if early is None:
        gc_control.locked = _lock_memory(settings, report)
    else:
        report.applied += early.applied
        report.refused += early.refused
        gc_control.locked = _LOCKED in early.applied or _LOCKED_ALL in early.applied
    for line in report.lines():
        (log.warning if "NOT" in line else log.info)(line)
    if settings.strict and report.refused:
        gc_control.restore()
        raise RealtimeError("; ".join(report.refused))
    return report, gc_control
