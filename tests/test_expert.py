"""Expert smoke test: the scripted expert solves a few init states of every task."""

import pytest

from flowvla_bench.experts.evaluate import run_expert_episodes, success_table, wilson


@pytest.mark.parametrize("index", range(10))
def test_expert_solves_first_states(index):
    results = run_expert_episodes("libero_spatial", index, [0, 1])
    failed = [r for r in results if not r["success"]]
    assert not failed, f"expert failed: {failed}"
    assert all(r["steps"] < 220 for r in results)


def test_wilson_interval_known_values():
    lo, hi = wilson(8, 10)
    assert abs(lo - 0.4902) < 1e-3 and abs(hi - 0.9433) < 1e-3
    lo, hi = wilson(0, 50)
    assert lo == 0.0 and abs(hi - 0.0713) < 1e-3


def test_success_table_lists_tasks_and_total():
    rows = [dict(task_index=0, task="a", success=True, steps=100),
            dict(task_index=0, task="a", success=False, steps=220),
            dict(task_index=1, task="b", success=True, steps=90)]
    table = success_table(rows)
    assert "| T00 a | 50% |" in table and "| T01 b | 100% |" in table
    assert "**66.7%**" in table
