"""Worker processes that end with the command that started them.

multiprocessing's Pool rather than concurrent.futures' ProcessPoolExecutor: leaving its `with`
block by an exception (Ctrl-C, SIGTERM) terminates the workers at once (Pool.__exit__ calls
terminate()), where the executor waits for every running task to finish.  The workers ignore
SIGINT (a Ctrl-C reaches the whole process group; the parent alone decides) and take SIGTERM's
default action, so the parent's terminate() ends them without a traceback."""
from __future__ import annotations

import multiprocessing
import signal


def _leave_signals_to_the_parent() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def worker_pool(workers: int) -> multiprocessing.pool.Pool:
    """A pool of `workers` processes; use it as a context manager."""
    return multiprocessing.Pool(workers, initializer=_leave_signals_to_the_parent)
