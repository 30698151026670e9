"""What every worker of ahrsref's own local Dask cluster does when it starts.

`IgnoreSigint`: a worker plugin that ignores SIGINT in the worker's process. A
Ctrl-C goes to the terminal's whole process group: only the client process should
answer it (one line, exit 130). The first workers inherit the ignored signal from
the client (`ahrsref.pipelines.cluster.open_client`); a worker the nanny starts
later (after a memory-limit kill, a crash) is spawned when the client answers
SIGINT again, and the scheduler gives it this plugin as it joins.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

from distributed import WorkerPlugin


class IgnoreSigint(WorkerPlugin):
    """Ignore SIGINT in the worker's process (only its main thread may set a handler)."""

    name = "ahrsref-ignore-sigint"

    def setup(self, worker: Any) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def ignores_sigint() -> bool:
    """Whether this process ignores SIGINT (asked of workers with ``client.run``)."""
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN
