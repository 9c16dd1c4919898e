"""Child-process hygiene: workers that never outlive the process that started them."""

from __future__ import annotations

import logging
import os
import signal

log = logging.getLogger(__name__)


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Ask Linux to send ``sig`` to this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``).

    Call it first thing in a worker process (a pool initializer). If the parent has already
    gone (this process was re-parented before the call) the process exits at once.
    Returns False where the call is unavailable (not Linux/glibc): workers may then outlive a
    parent killed with SIGKILL.
    """
    if os.name != "posix":
        return False
    parent = os.getppid()
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        if libc.prctl(PR_SET_PDEATHSIG, int(sig)) != 0:
            return False
    except (OSError, AttributeError):
        log.debug("prctl(PR_SET_PDEATHSIG) unavailable")
        return False
    if os.getppid() != parent:  # the parent died during the call
        os._exit(128 + int(sig))
    return True
