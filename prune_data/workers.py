"""Worker processes that end with the command that started them.

Takes nothing; gives :func:`die_with_parent`, the initializer of every process pool of the
toolchain (``synth --workers``, ``prune-eval run --workers``). A worker asks the kernel to kill
it when its parent dies (Linux ``PR_SET_PDEATHSIG``) and watches its parent's pid, so a killed
command never leaves workers behind that hold memory and keep computing.

Usage::

    ProcessPoolExecutor(max_workers=2, mp_context=spawn, initializer=die_with_parent)
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
POLL_S = 0.5


def _watch(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(POLL_S)


def die_with_parent() -> None:
    """Make this (worker) process exit when the process that started it is gone."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass  # the watcher below still ends it
    if os.getppid() != parent or parent == 1:
        os._exit(1)  # the parent died before the request above took effect
    threading.Thread(target=_watch, args=(parent,), name="die-with-parent", daemon=True).start()
