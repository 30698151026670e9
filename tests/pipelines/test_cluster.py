"""The local Dask cluster of tune and batch (a real scheduler and nanny-run workers on 127.0.0.1)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from ahrsref.pipelines.cluster import open_client
from ahrsref.pipelines.worker_setup import ignores_sigint


def _worker_state(client) -> tuple[int, bool] | None:
    """(pid, whether it ignores SIGINT) of the one worker, None while there is none."""
    try:
        pids = list(client.run(os.getpid).values())
        handlers = list(client.run(ignores_sigint).values())
    except OSError:
        return None
    return (pids[0], handlers[0]) if pids and handlers else None


@pytest.mark.slow
def test_a_worker_the_nanny_restarts_still_ignores_ctrl_c():
    """Ctrl-C reaches the process group: a worker started after the client answers SIGINT again
    (here: the nanny replacing a killed one) must ignore it too, or it prints a traceback."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (a batch shell ignores it)
    try:
        with open_client(workers=1) as client:
            state = _worker_state(client)
            assert state is not None and state[1] and state[0] != os.getpid(), state
            assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the client answers Ctrl-C
            os.kill(state[0], signal.SIGKILL)
            deadline = time.monotonic() + 30.0
            new = None
            while time.monotonic() < deadline:  # the new worker may be listed before its plugins ran
                new = _worker_state(client)
                if new is not None and new[0] != state[0] and new[1]:
                    break
                time.sleep(0.2)
            assert new is not None and new[0] != state[0], "the nanny started no new worker within 30 s"
            assert new[1], new
    finally:
        signal.signal(signal.SIGINT, old)
