"""Resumable parallel tasks: order, resumption, refusal of a store of other tasks."""

from __future__ import annotations

import concurrent.futures as cf

import pytest

from hemolib.tasks import TaskError, map_resumable


def square(x):
    return x * x


def test_results_in_task_order_through_processes(tmp_path):
    assert map_resumable(square, list(range(7)), tmp_path / "s", workers=2,
                         progress=False) == [x * x for x in range(7)]


class Interrupted(Exception):
    pass


def test_an_interrupted_run_resumes_with_what_is_missing(tmp_path):
    calls, first = [], [True]

    def recorded(x):
        calls.append(x)
        if x == 3 and first[0]:
            raise Interrupted  # the run stops after some results were stored
        return -x

    with cf.ThreadPoolExecutor(1) as pool:
        with pytest.raises(Interrupted):
            map_resumable(recorded, [0, 1, 2, 3, 4], tmp_path / "s", executor=pool, progress=False)
        stored = {i for i in range(5) if (tmp_path / "s" / f"result-{i:06d}.pkl").exists()}
        assert stored and 3 not in stored
        calls.clear()
        first[0] = False
        assert map_resumable(recorded, [0, 1, 2, 3, 4], tmp_path / "s", executor=pool,
                             progress=False) == [0, -1, -2, -3, -4]
    assert sorted(calls) == sorted(set(range(5)) - stored)  # nothing stored is computed again


def test_a_store_of_other_tasks_is_refused(tmp_path):
    with cf.ThreadPoolExecutor(1) as pool:
        map_resumable(square, [1, 2], tmp_path / "s", executor=pool, progress=False)
        with pytest.raises(TaskError, match="holds other tasks"):
            map_resumable(square, [1, 3], tmp_path / "s", executor=pool, progress=False)
        # keyed by their checksum, other tasks get a store of their own
        assert map_resumable(square, [1, 3], tmp_path / "k", executor=pool, progress=False,
                             keyed=True) == [1, 9]
        assert map_resumable(square, [2], tmp_path / "k", executor=pool, progress=False,
                             keyed=True) == [4]
        assert len(list((tmp_path / "k").iterdir())) == 2
