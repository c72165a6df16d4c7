"""One interface for running independent tasks (a study's participants): in-process, on a
local process pool, or on Ray. Pure (standard library; Ray only when asked).

:func:`run_tasks` runs ``fn(payload)`` for every ``(key, payload)`` task and returns one
:class:`TaskResult` per task, **in the order the tasks were given** (not the order they
finished), so the results are the same whichever executor ran them as long as ``fn``'s
randomness depends on the payload (seed per task key) and not on the process. A task
that raises is a failed result carrying the error text (type, message and the
traceback's last lines); the other tasks go on. ``on_result(result)`` is called in the
calling process as each task finishes (completion order), e.g. to append its row to a
:class:`~reach_drake.results.ResultsRun` at once.

Typical use in a study (rows written as they finish, failures recorded)::

    results = run_tasks(run_participant, [(spec["key"], spec) for spec in specs],
                        workers=args.workers, ray_address=args.ray,
                        on_result=lambda r: run.add(r.key, r.value if r.ok else
                                                    {"failed": True, "error": r.error}))

Executors:

* ``workers=0`` (default): in this process, one task after another.
* ``workers=N`` (N >= 1): a ``concurrent.futures.ProcessPoolExecutor`` with the
  ``spawn`` start method (a fresh interpreter per worker: no forked Drake or torch
  state; each worker imports what ``fn`` needs, a few seconds once). ``fn`` and the
  payloads must pickle, so ``fn`` must be a module-level function. If a worker process
  dies (killed, out of memory, a native crash), the tasks the pool did not finish are
  run again one by one, each in its own one-worker pool, so the death is charged to the
  task that causes it (a failed result "worker process died") and the others complete.
* ``ray_address="ADDRESS"``: Ray (optional extra, ``pip install '.[ray]'``),
  ``ray.init(address=ADDRESS)`` to join a running cluster (where ``reach_drake`` and
  ``fn``'s module must be installed), or ``"local"`` to start a private local one
  (``workers`` CPUs if given; its workers get the driver's ``sys.path``). Each task is a Ray remote call of the
  same wrapper, so failures are reported the same way.
"""

import os
import pickle
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from .results import UserError


@dataclass(frozen=True)
class TaskResult:
    """The outcome of one task.

    Attributes:
        key: the task's key.
        ok: True when ``fn`` returned.
        value: what ``fn`` returned (None when it failed).
        error: None, or ``"Type: message"`` plus the traceback's last lines.
        seconds: wall time of the call in its worker [s].
    """

    key: Any
    ok: bool
    value: Any = None
    error: str | None = None
    seconds: float = 0.0


def _call(fn: Callable, key, payload) -> TaskResult:
    """Run one task and catch its failure (the same wrapper in every executor)."""
    start = time.perf_counter()
    try:
        value = fn(payload)
    except BaseException as exc:  # noqa: BLE001 -- a failed task is data, not a crash
        if isinstance(exc, KeyboardInterrupt):
            raise
        tail = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)[-3:]).strip()
        return TaskResult(key, False, None, f"{type(exc).__name__}: {exc}\n{tail}",
                          time.perf_counter() - start)
    return TaskResult(key, True, value, None, time.perf_counter() - start)


def _normalise(tasks) -> list[tuple[Any, Any]]:
    items = list(tasks.items()) if isinstance(tasks, dict) else list(tasks)
    out, seen = [], set()
    for i, item in enumerate(items):
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise ValueError(f"task {i} must be a (key, payload) pair (tuple); got {item!r:.200}")
        key, payload = item
        try:
            hash(key)
        except TypeError:
            raise ValueError(f"task {i}: key {key!r} is not hashable") from None
        if key in seen:
            raise ValueError(f"task key {key!r} appears twice")
        seen.add(key)
        out.append((key, payload))
    return out


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="task")


def run_tasks(fn: Callable[[Any], Any], tasks: Iterable, *, workers: int = 0,
              ray_address: str | None = None, progress: bool = True,
              on_result: Callable[[TaskResult], None] | None = None,
              desc: str = "tasks") -> list[TaskResult]:
    """Run ``fn(payload)`` for each ``(key, payload)`` of ``tasks`` (module docstring).

    Args:
        fn: the task function (module-level for ``workers >= 1`` and Ray).
        tasks: ``(key, payload)`` pairs or a dict key -> payload; keys unique, hashable.
        workers: 0 in-process; N >= 1 a spawn process pool of N; with Ray, CPUs of a
            ``"local"`` cluster.
        ray_address: run on Ray at this address (``"local"`` for a private one).
        progress: show a tqdm bar.
        on_result: called with each :class:`TaskResult` as it finishes (completion order).
        desc: the progress bar's label.
    Returns:
        One :class:`TaskResult` per task, in the order of ``tasks``.
    """
    if not callable(fn):
        raise TypeError(f"fn must be callable; got {type(fn).__name__}")
    if int(workers) != workers or workers < 0:
        raise UserError(f"--workers must be an integer >= 0; got {workers!r}")
    items = _normalise(tasks)
    bar = _progress(len(items), progress, desc)
    done: dict[Any, TaskResult] = {}

    def record(result: TaskResult) -> None:
        done[result.key] = result
        if bar is not None:
            bar.update(1)
            if not result.ok:
                bar.set_postfix_str(f"failed: {result.key}")
        if on_result is not None:
            on_result(result)

    try:
        if ray_address is not None:
            _run_ray(fn, items, ray_address, int(workers), record)
        elif workers == 0:
            for key, payload in items:
                record(_call(fn, key, payload))
        else:
            _run_pool(fn, items, int(workers), record)
    finally:
        if bar is not None:
            bar.close()
    return [done[key] for key, _ in items]


def _check_picklable(fn, items) -> None:
    try:
        pickle.dumps(fn)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"fn {getattr(fn, '__qualname__', fn)!r} cannot be sent to worker processes "
                         f"(define it at module level): {exc}") from None
    for key, payload in items:
        try:
            pickle.dumps(payload)
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"task {key!r}: payload cannot be sent to worker processes: {exc}") from None


def _run_pool(fn, items, workers: int, record) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    _check_picklable(fn, items)
    context = multiprocessing.get_context("spawn")
    unfinished = []
    with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=context) as pool:
        futures = {pool.submit(_call, fn, key, payload): (key, payload) for key, payload in items}
        for future in as_completed(futures):
            try:
                record(future.result())
            except BrokenProcessPool:
                unfinished.append(futures[future])
    # A worker died (killed, out of memory, a crash in native code): which task did it
    # is unknown, so every task the broken pool did not finish runs again alone in a
    # one-worker pool, where a death is charged to the right task.
    order = {k: i for i, (k, _) in enumerate(items)}
    for key, payload in sorted(unfinished, key=lambda kp: order[kp[0]]):
        with ProcessPoolExecutor(max_workers=1, mp_context=context) as solo:
            try:
                record(solo.submit(_call, fn, key, payload).result())
            except BrokenProcessPool as exc:
                record(TaskResult(key, False, None, f"worker process died: {exc}"))


def _run_ray(fn, items, address: str, workers: int, record) -> None:
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs Ray, an optional extra: pip install '.[ray]' in the "
                        "reach_drake checkout (or pip install ray)") from None
    if not ray.is_initialized():
        if address == "local":
            # the workers see the driver's modules (sys.path), as a process pool's do
            path = os.pathsep.join(p for p in sys.path if p)
            ray.init(num_cpus=workers or None, include_dashboard=False, ignore_reinit_error=True,
                     log_to_driver=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
        else:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(_call)
    refs = {remote.remote(fn, key, payload): key for key, payload in items}
    waiting = list(refs)
    while waiting:
        ready, waiting = ray.wait(waiting, num_returns=1)
        for ref in ready:
            try:
                record(ray.get(ref))
            except Exception as exc:  # noqa: BLE001 -- a worker lost by Ray
                record(TaskResult(refs[ref], False, None, f"ray task failed: {type(exc).__name__}: {exc}"))


def default_workers() -> int:
    """A sensible ``--workers`` for this machine: the CPUs available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1
