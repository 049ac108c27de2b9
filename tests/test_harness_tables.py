"""Success tables: Wilson intervals, training-seed aggregation, grasp, marked small cells."""

import math

import numpy as np
import pytest

from flowvla_bench.harness.tables import (
    FEW,
    paired_markdown,
    paired_table,
    seed_table,
    success_table,
    to_csv_frame,
    to_markdown,
    wilson_interval,
)


def wilson_closed_form(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson (1927): (p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)."""
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


@pytest.mark.parametrize(("k", "n", "low", "high"), [
    # published values (e.g. Newcombe 1998, Table I; Brown, Cai & DasGupta 2001)
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (50, 50, 0.9287, 1.0),
])
def test_wilson_interval_matches_published_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4), f"lower bound for {k}/{n}"
    assert hi == pytest.approx(high, abs=1e-4), f"upper bound for {k}/{n}"


@pytest.mark.parametrize(("k", "n"), [(1, 7), (3, 20), (37, 50), (499, 500)])
def test_wilson_interval_matches_closed_form(k, n):
    assert wilson_interval(k, n) == pytest.approx(wilson_closed_form(k, n), abs=1e-9)


def _records(agent, suite, successes, seed=None, grasps=None, task="t0"):
    return [{"agent": agent, "suite": suite, "task": task, "variant": None,
             "train_seed": seed, "success": bool(s),
             "grasp": None if grasps is None else bool(grasps[i])}
            for i, s in enumerate(successes)]


def test_single_seed_cell_has_its_wilson_interval_and_count():
    cells, _ = success_table(_records("a", "s", [1] * 30 + [0] * 20))
    row = cells.iloc[0]
    assert (row["n"], row["successes"], row["n_seeds"]) == (50, 30, 1)
    assert (row["ci_low"], row["ci_high"]) == pytest.approx(wilson_interval(30, 50))
    assert not row["few"]


def test_several_training_seeds_give_mean_and_std_and_keep_per_seed_cis():
    rates = {0: 0.6, 1: 0.8, 2: 0.7}
    recs = [r for seed, p in rates.items()
            for r in _records("a", "s", [1] * int(p * 20) + [0] * int((1 - p) * 20 + 0.5),
                              seed=seed)]
    cells, per_seed = success_table(recs)
    row = cells.iloc[0]
    assert row["n_seeds"] == 3 and row["n"] == 60
    assert row["success"] == pytest.approx(np.mean(list(rates.values())))
    assert row["success_std"] == pytest.approx(np.std(list(rates.values()), ddof=1))
    assert math.isnan(row["ci_low"]), "a multi-seed cell has no single Wilson interval"
    csv = to_csv_frame(cells, per_seed, ["agent", "suite"])
    seeds = csv[csv["row"] == "seed"]
    assert sorted(seeds["train_seed"]) == ["0", "1", "2"]
    for _, s in seeds.iterrows():
        assert (s["ci_low"], s["ci_high"]) == pytest.approx(
            wilson_interval(int(s["successes"]), int(s["n"]))), "per-seed CI kept in the CSV"
    assert (csv["row"] == "mean").sum() == 1
    assert "±" in to_markdown(cells, ["agent", "suite"])


def test_small_cells_are_marked_not_hidden():
    recs = _records("a", "s", [1, 0, 1]) + _records("b", "s", [1] * 25)
    cells, _ = success_table(recs, min_episodes=20)
    assert list(cells["agent"]) == ["a", "b"], "the small cell is still in the table"
    assert list(cells["few"]) == [True, False]
    text = to_markdown(cells, ["agent", "suite"])
    line_a = next(line for line in text.splitlines() if line.startswith("| a "))
    assert FEW in line_a and "fewer than 20 episodes" in text


def test_grasp_is_reported_where_records_have_it():
    recs = _records("a", "simpler_x", [1, 0, 0, 0], grasps=[1, 1, 0, 1]) \
        + _records("b", "libero_spatial", [1, 1])
    cells, _ = success_table(recs)
    by_agent = cells.set_index("agent")
    assert by_agent.loc["a", "grasp"] == pytest.approx(0.75)
    assert math.isnan(by_agent.loc["b", "grasp"])
    assert "grasp" in to_markdown(cells, ["agent", "suite"])


def test_grouping_by_variant_factor():
    recs = _records("a", "s", [1, 1]) + [
        {**r, "variant": v} for r, v in zip(_records("a", "s", [0, 1, 0]),
                                            ["lighting=darker", "lighting=brighter",
                                             "table=wood"], strict=True)]
    cells, _ = success_table(recs, by=["agent", "suite", "factor"])
    assert dict(zip(cells["factor"], cells["n"], strict=True)) == {
        "lighting": 2, "none": 2, "table": 1}


def test_unknown_grouping_column_is_a_clear_error():
    with pytest.raises(ValueError, match="valid: agent, suite, task_index, task"):
        success_table(_records("a", "s", [1]), by=["agent", "colour"])


def paired_records(successes, agent, seed=0, **kw):
    return [{"kind": "episode", "agent": agent, "suite": "libero_spatial", "task_index": t,
             "task": f"t{t}", "trial": i, "init_state": i, "seed": i, "variant": None,
             "success": bool(ok), "train_seed": seed, **kw}
            for t, row in enumerate(successes) for i, ok in enumerate(row)]


def test_paired_difference_counts_discordant_states_and_matches_mcnemar():
    from scipy.stats import binomtest

    from flowvla_bench.stats import paired_difference

    rng = np.random.default_rng(0)
    a = (rng.random(200) < 0.5).astype(float)
    b = np.where(rng.random(200) < 0.3, 1.0, a)  # B = A, plus successes on some states
    r = paired_difference(a, b)
    only_b, only_a = int(((b == 1) & (a == 0)).sum()), int(((a == 1) & (b == 0)).sum())
    assert (r.b_better, r.a_better, r.n) == (only_b, only_a, 200) and only_a == 0
    assert r.diff == pytest.approx(b.mean() - a.mean())
    assert r.p_value == pytest.approx(binomtest(only_b, only_b + only_a).pvalue)  # McNemar
    assert r.ci_low < r.diff < r.ci_high and r.ci_low > 0, "B is better on every state it differs"
    assert paired_difference(a, b) == r, "seeded: the same records give the same interval"
    same = paired_difference(a, a)
    assert (same.diff, same.ci_low, same.ci_high, same.p_value) == (0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="equal-length"):
        paired_difference(a, b[:10])


def test_paired_table_pairs_by_state_averages_seeds_and_refuses_disjoint_states():
    a = paired_records([[1, 0, 0, 1], [0, 0, 1, 1]], "bc")
    b = (paired_records([[1, 1, 0, 1], [1, 0, 1, 1]], "bc5", seed=0)
         + paired_records([[1, 1, 1, 1], [0, 0, 1, 1]], "bc5", seed=1))
    ((key, r),) = paired_table(a, b)
    assert key == ("libero_spatial",) and r.n == 8
    assert r.b == pytest.approx(np.mean([1, 1, .5, 1, .5, 0, 1, 1])), "seeds averaged per state"
    assert (r.b_better, r.a_better) == (3, 0)
    per_task = paired_table(a, b, by=("suite", "task_index"))
    assert [k for k, _ in per_task] == [("libero_spatial", 0), ("libero_spatial", 1)]
    text = paired_markdown(per_task, ("suite", "task_index"), ("bc", "bc5"))
    assert "| libero_spatial | 0 | 4 | 50.0% | 87.5% | +37.5 [" in text
    other = [{**r, "init_state": r["init_state"] + 10} for r in b]
    with pytest.raises(ValueError, match="share no"):
        paired_table(a, other)


def test_seed_table_compares_per_seed_rates_on_shared_states_with_welch():
    from scipy.stats import ttest_ind

    a = (paired_records([[1, 0, 0, 1]], "full", seed=0)
         + paired_records([[1, 1, 0, 0]], "full", seed=1)
         + paired_records([[0, 0, 0, 1]], "full", seed=2))
    b = (paired_records([[1, 1, 1, 0, 1]], "no_cot", seed=0)  # state 4: full never ran it
         + paired_records([[1, 0, 0, 1]], "no_cot", seed=1))
    r = seed_table(a, b)
    want = ttest_ind([.75, .5], [.5, .5, .25], equal_var=False)
    assert (r.seeds_a, r.seeds_b) == (3, 2)
    assert r.diff == pytest.approx(.625 - 5 / 12), "rates over states 0..3 only"
    assert r.p_value == pytest.approx(want.pvalue)
    assert (r.ci_low, r.ci_high) == pytest.approx(tuple(want.confidence_interval()))
    paired = paired_table(a, b)[0][1]
    assert paired.diff == pytest.approx(r.diff) and paired.ci_low > r.ci_low, \
        "the same difference; the interval over seeds is wider than the one over states"
    with pytest.raises(ValueError, match="at least two training seeds"):
        seed_table(a, b[:5])
    with pytest.raises(ValueError, match="share no"):
        seed_table(a, [{**x, "init_state": x["init_state"] + 10} for x in b])


def test_compare_command_prints_the_paired_table(tmp_path, capsys):
    import json

    from flowvla_bench.cli import main

    for name, rows in (("a", [[1, 0, 0, 1]]), ("b", [[1, 1, 1, 1]])):
        (tmp_path / f"{name}.jsonl").write_text("".join(
            json.dumps(r) + "\n" for r in paired_records(rows, name)))
    main(["compare", str(tmp_path / "a.jsonl"), str(tmp_path / "b.jsonl"), "--names", "x,y"])
    out = capsys.readouterr().out
    assert "| libero_spatial | 4 | 50.0% | 100.0% | +50.0 [" in out and "y − x" in out
