import os
import time

import pytest

from prune_data.workers import THREAD_VARIABLES, WorkerDiedError, ordered_map, thread_env


def slow_square(k: int, delay_s: float) -> tuple[int, int, str | None]:
    time.sleep(delay_s)
    return k, k * k, os.environ.get("OMP_NUM_THREADS")


def fail_at(k: int, bad: int) -> int:
    if k == bad:
        raise ValueError(f"bad {k}")
    return k


def die_at(k: int, bad: int) -> int:
    if k == bad:
        os._exit(3)
    return k


def test_results_come_in_input_order_whatever_finishes_first():
    # the first calls take longest: a map yielding in completion order would reverse them
    args = [(k, 0.05 * (5 - k)) for k in range(6)]
    got = list(ordered_map(slow_square, args, workers=2, in_flight=4))
    assert [g[:2] for g in got] == [(k, k * k) for k in range(6)]
    assert {g[2] for g in got} == {thread_env(2)["OMP_NUM_THREADS"]}  # workers share the cores out


def test_one_local_worker_runs_in_this_process():
    assert [k for k, *_ in ordered_map(slow_square, [(1, 0.0), (2, 0.0)], workers=1)] == [1, 2]


def test_an_error_of_the_function_is_raised_here():
    with pytest.raises(ValueError, match="bad 2"):
        list(ordered_map(fail_at, [(k, 2) for k in range(5)], workers=2))


def test_a_dead_worker_is_named_not_hung():
    with pytest.raises(WorkerDiedError, match="died"):
        list(ordered_map(die_at, [(k, 1) for k in range(4)], workers=2))


def test_thread_env_shares_the_cores():
    env = thread_env(os.cpu_count() or 1)
    assert set(env) == set(THREAD_VARIABLES) and env["OMP_NUM_THREADS"] == "1"
    assert thread_env(1)["OMP_NUM_THREADS"] == str(os.cpu_count() or 1)
    with pytest.raises(ValueError, match="at least 1"):
        list(ordered_map(fail_at, [(0, 1)], workers=0))


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_workers_outlive_the_thread_that_starts_the_map(executor):
    """Worker processes die with the thread that started them: a block build, whose rows Lance
    pulls in its own short-lived threads, lost its Ray node mid-way. Here a thread makes the map,
    pulls the first result and ends; this thread pulls the rest."""
    import threading

    box = {}

    def start() -> None:
        box["results"] = ordered_map(slow_square, [(k, 0.3) for k in range(6)], workers=2, executor=executor,
                                     in_flight=2)
        box["first"] = next(box["results"])

    puller = threading.Thread(target=start)
    puller.start()
    puller.join()
    time.sleep(1.0)  # the puller is gone: children it had started would be killed by now
    got = [box["first"], *box["results"]]
    assert [g[0] for g in got] == list(range(6))
