"""The Dask side shared by `ahrsref tune` and `ahrsref batch`: a client, and results that never abort.

* `open_client(scheduler, workers, memory_limit)`: a context manager yielding a
  `distributed.Client`: to ``scheduler`` (an address ``tcp://HOST:PORT`` or a
  scheduler file) when given, else to a `LocalCluster` of ``workers`` single-thread
  processes (default the CPU count), each with ``memory_limit`` (e.g. ``"2GB"``;
  default Dask's own share of the machine). With a scheduler the workers' own limit
  applies (``dask worker --memory-limit``). A scheduler that cannot be reached is an
  `InputError` naming it. Dask's own logging is silenced. The local workers ignore
  SIGINT, those the nanny starts later too (`ahrsref.pipelines.worker_setup`): a
  Ctrl-C is answered by the client process alone.
* `completed(futures)`: yields ``(future, result, error)`` as each future ends, in
  the order they end; ``error`` is the one-line ``type: message`` of whatever getting
  the result raised (the task's own exception, `distributed.KilledWorker` when its
  workers died, `CancelledError`, a lost connection), ``result`` None then. A
  failure is a value, never the end of the loop. Each future is released once
  its result is had: a worker that dies later, holding that result, does not make
  the scheduler run the task again (a batch task writes its outputs: twice
  would replace them behind the row's back).
* `one_line(exc)`: ``type: first line of the message``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ahrsref.errors import InputError

#: Loggers of distributed that would otherwise print worker deaths and retries on stderr.
QUIET_LOGGERS = ("distributed", "distributed.worker", "distributed.scheduler", "distributed.nanny",
                 "distributed.core", "distributed.comm", "distributed.client")


def one_line(exc: BaseException) -> str:
    """``type: message``, the message's first line only."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def check_memory_limit(memory_limit: str | None) -> str | None:
    """A memory limit Dask understands (``2GB``, ``500MiB``, ``auto``), else an InputError."""
    if memory_limit is None or memory_limit == "auto":
        return memory_limit
    from dask.utils import parse_bytes

    try:
        n = parse_bytes(memory_limit)
    except (ValueError, TypeError):
        raise InputError(f"--memory-limit {memory_limit}: expected a size such as 2GB or 500MiB") from None
    if n <= 0:
        raise InputError(f"--memory-limit {memory_limit}: expected a positive size")
    return memory_limit


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this (main) thread's process while the block runs, then as it was."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None,
                memory_limit: str | None = None) -> Iterator[Any]:
    """A client to ``scheduler`` or to a new local cluster (see the module docs); closed on exit."""
    from distributed import Client, LocalCluster

    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected at least 1")
    check_memory_limit(memory_limit)
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    cluster = None
    try:
        if scheduler:
            sched = Path(scheduler)
            client = Client(scheduler_file=str(sched), timeout="20s") if sched.is_file() else \
                Client(scheduler, timeout="20s")
        else:
            # Ctrl-C goes to the whole process group: the worker processes start with SIGINT ignored
            # (inherited), so only this process answers it (one line, exit 130), not every worker
            # with a traceback; the cluster is closed on the way out
            with _sigint_ignored():
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                       processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL,
                                       memory_limit=memory_limit or "auto")
            client = Client(cluster)
    except (OSError, ValueError, TypeError, KeyError, AssertionError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise InputError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({one_line(exc)})") from None
    try:
        if cluster is not None:
            from ahrsref.pipelines.worker_setup import IgnoreSigint

            client.register_plugin(IgnoreSigint())  # workers the nanny starts later, too
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def completed(futures: list[Any]) -> Iterator[tuple[Any, Any, str | None]]:
    """``(future, result, None)`` or ``(future, None, error line)`` for each future as it ends."""
    from distributed import as_completed

    for fut in as_completed(futures):
        try:
            result = fut.result()
        except BaseException as exc:  # KilledWorker, CancelledError, the task's own error, a lost scheduler
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            fut.release()
            yield fut, None, one_line(exc)
            continue
        fut.release()  # else a worker lost later would make the scheduler compute it again
        yield fut, result, None
