"""``youbot-hil warmup``: build the compiled-kernel cache once, at install time.

The TPIK solvers run numba kernels; the first use compiles them (about 25 s on a desktop
core, 1 to 2 minutes on the Atom D510) and numba caches the result in ``NUMBA_CACHE_DIR``
(the service's ``/var/cache/youbot-hil/numba``, deploy/youbot-hil-agent.service) or next
to the installed package. Run it as the service user with the service's environment
(docs/onboard-install.md); every later start only loads the cache (about 0.5 s).
"""

from __future__ import annotations

import argparse
import time

from youbot_hil.tools.cli import status


def configure(p: argparse.ArgumentParser) -> None:
    """The arguments of ``youbot-hil warmup``."""
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Compile or load every kernel; print where the cache is and how long it took."""
    from youbot_hil.control import jit

    print(f"warmup: {jit.cache_description()}", flush=True)
    print(f"warmup: compiling or loading the control kernels ({jit.EXPECTED_COMPILE} when "
          "the cache is cold, about 0.5 s when warm)", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    jit.warmup(announce=None, complete=True)
    print(f"warmup: done in {time.perf_counter() - t0:.1f} s; {jit.cache_description()}")
    return status.OK
