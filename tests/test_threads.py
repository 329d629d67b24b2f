"""youbot_hil.common.threads: a helper thread follows its real-time loop's priority."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import os, threading
    from youbot_hil.common.threads import follow_fifo
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait)
    helper.start()
    tid = helper.native_id
    before = follow_fifo(tid, "test")  # the caller is not FIFO: nothing changes
    print("before", before, os.sched_getscheduler(tid) == os.SCHED_OTHER)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(7))
    except PermissionError:
        print("refused")
    else:
        after = follow_fifo(tid, "test")
        print("after", after, os.sched_getscheduler(tid) == os.SCHED_FIFO,
              os.sched_getparam(tid).sched_priority)
        print("gone", follow_fifo(2**22 + 12345, "test"))  # no such thread: refused
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    print("none", follow_fifo(None, "test"))
    stop.set()
    helper.join()
    """
)


def test_a_helper_thread_runs_one_below_its_fifo_loop() -> None:
    """Not FIFO: nothing is changed; FIFO at 7: the helper gets FIFO 6 (in a child process,
    so the test runner itself never runs SCHED_FIFO)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("SCHED_FIFO per thread is Linux's")
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], check=True, capture_output=True, text=True, timeout=60
    ).stdout.split("\n")
    assert out[0] == "before None True"
    if out[1] == "refused":
        assert out[2] == "none None"
        pytest.skip("SCHED_FIFO is not permitted here (needs CAP_SYS_NICE or an rtprio limit)")
    assert out[1] == "after 6 True 6"
    assert out[2] == "gone 0"
    assert out[3] == "none None"
