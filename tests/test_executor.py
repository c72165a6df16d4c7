"""Tests of reach_drake.executor: the same results in-process, on a process pool and on
Ray; failed tasks are recorded, not raised."""

import os
import sys

import numpy as np
import pytest

from reach_drake.executor import TaskResult, run_tasks
from reach_drake.results import UserError


def noisy_sum(payload):
    """A task whose randomness depends on its payload (seed per key), as studies do."""
    seed, n = payload
    if n < 0:
        raise ValueError(f"n must be >= 0; got {n}")
    return float(np.random.default_rng(seed).normal(size=n).sum())


def die_on_three(payload):
    if payload == 3:
        os._exit(3)  # the worker process dies (as if killed or out of memory)
    return payload * 10


TASKS = [(f"p{i}", (1000 + i, 5 + i)) for i in range(6)] + [("bad", (7, -1))]


def check_results(results):
    assert [r.key for r in results] == [k for k, _ in TASKS]  # task order, not completion
    for r, (_, payload) in zip(results[:-1], TASKS[:-1]):
        assert r.ok and r.error is None
        assert r.value == noisy_sum(payload)
    bad = results[-1]
    assert not bad.ok and bad.value is None
    assert bad.error.startswith("ValueError: n must be >= 0; got -1")


def test_in_process_and_pool_give_identical_results_and_record_failures():
    seen = []
    serial = run_tasks(noisy_sum, TASKS, progress=False, on_result=seen.append)
    check_results(serial)
    assert sorted(r.key for r in seen) == sorted(k for k, _ in TASKS)
    pooled = run_tasks(noisy_sum, dict(TASKS), workers=2, progress=False)
    check_results(pooled)
    assert [(r.key, r.ok, r.value) for r in pooled] == [(r.key, r.ok, r.value) for r in serial]


def test_a_dead_worker_fails_only_its_own_task():
    results = run_tasks(die_on_three, [(i, i) for i in range(5)], workers=2, progress=False)
    assert [r.ok for r in results] == [True, True, True, False, True]
    assert [r.value for r in results if r.ok] == [0, 10, 20, 40]
    assert "worker process died" in results[3].error


def test_bad_tasks_and_functions_are_rejected():
    with pytest.raises(ValueError, match="appears twice"):
        run_tasks(noisy_sum, [("a", (1, 1)), ("a", (2, 2))], progress=False)
    with pytest.raises(ValueError, match="pair"):
        run_tasks(noisy_sum, [("a", (1, 1), 3)], progress=False)
    with pytest.raises(ValueError, match="pair"):
        run_tasks(noisy_sum, [{"key": "a", "n": 1}], progress=False)
    with pytest.raises(ValueError, match="module level"):
        run_tasks(lambda p: p, [("a", 1)], workers=2, progress=False)
    with pytest.raises(UserError, match="--workers"):
        run_tasks(noisy_sum, TASKS, workers=-1, progress=False)


def test_missing_ray_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(UserError, match=r"pip install '\.\[ray\]'"):
        run_tasks(noisy_sum, TASKS, ray_address="local", progress=False)


@pytest.mark.ray
def test_ray_local_cluster_gives_the_same_results():
    import ray  # optional extra: pip install '.[ray]', then python -m pytest -m ray

    try:
        results = run_tasks(noisy_sum, TASKS, ray_address="local", workers=2, progress=False)
    finally:
        ray.shutdown()
    check_results(results)
    assert all(isinstance(r, TaskResult) for r in results)
