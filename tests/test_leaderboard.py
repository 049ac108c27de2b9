"""Leaderboards: regenerated from records, checked against them, provenance required."""

import json
from pathlib import Path

import pytest
from scipy.stats import ttest_ind

from flowvla_bench.cli import main
from flowvla_bench.experiments.pages import PAPER_PAGES
from flowvla_bench.harness import leaderboard
from flowvla_bench.harness.leaderboard import NOT_RUN, README_BLOCK
from flowvla_bench.harness.tables import wilson_interval

REPO = Path(__file__).resolve().parents[1]
PROV = {"version": "0.1.0", "git_sha": "abc1234", "command": "flowvla-bench run ...",
        "checkpoint": None, "checkpoint_hash": None, "train_seed": None, "kind": "episode"}


def build(root):  # as ``flowvla-bench leaderboard build``: with the paper's pages
    return leaderboard.build(root, (PAPER_PAGES,))


def check(root):
    return leaderboard.check(root, (PAPER_PAGES,))


def episode(agent, suite, task_index, trial, success, **kw):
    return {**PROV, "agent": agent, "suite": suite, "task_index": task_index,
            "task": f"task_{task_index}", "trial": trial, "init_state": trial, "seed": trial,
            "variant": None, "success": success, "grasp": None, "steps": 100,
            "max_steps": 220, "wall_s": 1.0, "failure_reason": None, **kw}


def write(root: Path, name: str, records: list[dict]) -> None:
    (root / "results").mkdir(parents=True, exist_ok=True)
    with open(root / "results" / name, "a") as f:
        f.writelines(json.dumps(r) + "\n" for r in records)


@pytest.fixture
def board(tmp_path):
    write(tmp_path, "scripted.jsonl",
          [episode("scripted", "libero_spatial", t, i, True) for t in range(2) for i in range(5)])
    write(tmp_path, "random.jsonl",
          [episode("random", "libero_spatial", t, i, i == 0) for t in range(2) for i in range(5)])
    build(tmp_path)
    return tmp_path


def test_built_leaderboard_passes_check_and_shows_the_records(board):
    assert check(board) == []
    text = (board / "libero.md").read_text()
    lo, hi = wilson_interval(2, 10)
    assert f"20.0% [{100 * lo:.1f}, {100 * hi:.1f}] n=10" in text, "random: 2/10 with its CI"
    row = next(line for line in text.splitlines() if line.startswith("| scripted |"))
    assert row.count(NOT_RUN) == 4, "Object, Goal, Long and Avg are not run"
    assert "`abc1234`" in text and "flowvla-bench run ..." in text, "provenance is stated"
    for name in ("simpler.md", "ablations.md", "world_model.md", "metaworld.md",
                 "robustness.md"):
        assert NOT_RUN in (board / name).read_text(), f"{name}: empty cells say not run"


def test_check_fails_when_the_markdown_was_edited(board):
    path = board / "libero.md"
    path.write_text(path.read_text().replace("20.0%", "90.0%"))
    problems = check(board)
    assert len(problems) == 1 and "libero.md is not what the records produce" in problems[0]
    assert "90.0%" in problems[0], "the problem shows the diff"


def test_check_fails_when_records_change_without_a_rebuild(board):
    write(board, "random.jsonl", [episode("random", "libero_spatial", 0, 9, True)])
    assert any("libero.md is not what the records produce" in p for p in check(board))


def test_check_fails_on_a_record_without_provenance(board):
    bad = episode("random", "libero_spatial", 1, 9, False)
    del bad["git_sha"]
    bad["command"] = ""
    write(board, "random.jsonl", [bad])
    (problem,) = check(board)
    assert "results/random.jsonl:11: record lacks provenance (git_sha, command)" in problem


def test_check_fails_when_two_trainings_share_a_training_seed(board):
    """A cell averages one checkpoint per seed; a retrained checkpoint evaluated under the
    same seed would silently be pooled with the old one."""
    for ckpt in ("aaaa", "bbbb"):
        write(board, "bc.jsonl", [episode("bc", "libero_spatial", 0, i, True, train_seed=0,
                                          checkpoint=f"runs/{ckpt}", checkpoint_hash=ckpt)
                                  for i in range(3)])
    (problem,) = check(board)
    assert "bc on libero_spatial, training seed 0: records of 2 checkpoints (aaaa, bbbb)" \
        in problem


def test_readme_results_block_is_written_by_build_and_checked(tmp_path):
    root = tmp_path / "leaderboards"
    write(root, "bc.jsonl", [episode("bc", s, 0, i, i < 3) for s in
                             ("libero_spatial", "libero_object", "libero_goal", "libero_long")
                             for i in range(4)])
    readme = tmp_path / "README.md"
    start, end = README_BLOCK
    readme.write_text(f"# title\n\n{start}\nold table\n{end}\n\nafter\n")
    build(root)
    text = readme.read_text()
    assert "| bc | 75.0% | 75.0% | 75.0% | 75.0% | 75.0% |" in text
    assert text.startswith("# title\n") and text.endswith("\nafter\n") and "old" not in text
    assert check(root) == []
    readme.write_text(text.replace("| bc | 75.0%", "| bc | 95.0%"))
    (problem,) = check(root)
    assert "README.md is not what the records produce" in problem


def test_simpler_table_has_visual_matching_and_variant_aggregation_with_grasp(tmp_path):
    suite = "simpler_carrot_on_plate"
    recs = [episode("scripted", suite, 0, i, i < 3, grasp=True) for i in range(4)]
    recs += [episode("scripted", suite, 0, i, i < 1, grasp=i < 2, variant=v)
             for v in ("lighting=darker", "table=wood") for i in range(4)]
    # a robustness level is not SimplerEnv's variant aggregation: it must not count
    recs += [episode("scripted", suite, 0, i, True, variant="robot_init=small") for i in range(4)]
    write(tmp_path, "s.jsonl", recs)
    build(tmp_path)
    text = (tmp_path / "simpler.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| scripted |"))
    assert "75.0% [" in row and "100.0%" in row, "visual matching: 3/4 success, grasp 4/4"
    assert "25.0% (k=2) n=8" in row and "50.0%" in row, "variant aggregation over 2 factors"
    assert "per factor" in text


def test_robustness_runs_go_to_their_own_page_paired_with_their_base(tmp_path):
    write(tmp_path, "bc.jsonl", [episode("bc", "libero_object", 0, i, True) for i in range(4)])
    # a robustness run: its base scene repeats states 0..3, which libero.md counts once
    run = {"command": "flowvla-bench run --agent bc --protocol robustness --trials 4"}
    recs = [episode("bc", "libero_object", 0, i, i < 3, **run) for i in range(4)]
    recs += [episode("bc", "libero_object", 0, i, i < 1, variant="layout=large", **run)
             for i in range(4)]
    recs += [episode("bc", "libero_object", 0, i, True, variant="language=synonym",
                     protocol="robustness") for i in range(4)]  # as runs record it now
    write(tmp_path, "robust.jsonl", recs)
    build(tmp_path)
    libero = (tmp_path / "libero.md").read_text()
    assert "100.0% [" in libero and "n=4" in libero, "only the plain run's 4 episodes count"
    text = (tmp_path / "robustness.md").read_text()
    row = next(line for line in text.splitlines() if "| layout | large |" in line)
    assert "| 4 | 75.0% | 25.0% | -50.0 [" in row, "paired over the 4 shared states"
    assert any("| language | synonym |" in line and "| +25.0 [" in line
               for line in text.splitlines())
    assert check(tmp_path) == []


def test_runs_on_regenerated_init_states_get_their_own_row(tmp_path):
    """A record of states the suite no longer ships is never averaged with the current ones,
    nor with a record of another earlier set."""
    from flowvla_bench.envs.suites import get_suite

    now = get_suite("libero_object").init_states_digest()
    write(tmp_path, "bc.jsonl",
          [episode("bc", "libero_object", 0, i, True, init_states=now) for i in range(4)]
          + [episode("bc", "libero_object", 0, i, False, init_states="0123456789abcdef")
             for i in range(4)]
          + [episode("bc", "libero_object", 0, i, i < 2, init_states="fedcba9876543210")
             for i in range(4)]
          + [episode("bc", "libero_object", 0, i, i < 1, init_states="b928f0751b59c049")
             for i in range(4)])
    build(tmp_path)
    rows = [line for line in (tmp_path / "libero.md").read_text().splitlines()
            if line.startswith("| bc")]
    assert any(line.startswith("| bc | not run | 100.0% [") for line in rows), rows
    # and two earlier sets of states are never pooled with each other either
    assert any(line.startswith("| bc (states before 01234567) | not run | 0.0% [")
               for line in rows), rows
    assert any(line.startswith("| bc (states before fedcba98) | not run | 50.0% [")
               for line in rows), rows
    # a set the suite once shipped is named by the commit that replaced it
    assert any(line.startswith("| bc (states before 06c19eb) | not run | 25.0% [")
               for line in rows), rows


def test_a_digest_made_blind_to_the_layout_counts_as_the_same_states(tmp_path):
    """Records whose digest hashed the state vectors alone (before 7b90047) share the row of
    today's records when 472686a left their suite's states and layout alone."""
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.leaderboard import LAYOUT_BLIND

    now = get_suite("libero_object").init_states_digest()
    blind = next(old for old, new in LAYOUT_BLIND.items() if new == now)
    write(tmp_path, "bc.jsonl",
          [episode("bc", "libero_object", 0, i, True, init_states=now) for i in range(2)]
          + [episode("bc", "libero_object", 0, i, i < 1, init_states=blind) for i in range(2, 4)])
    build(tmp_path)
    rows = [line for line in (tmp_path / "libero.md").read_text().splitlines()
            if line.startswith("| bc")]
    assert rows[0].startswith("| bc | not run | 50.0% [") and "states before" not in str(rows)


def test_leaderboard_cli_build_then_check(board, capsys):
    main(["leaderboard", "check", "--root", str(board)])
    assert "passed" in capsys.readouterr().out
    (board / "ablations.md").write_text("edited\n")
    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", "check", "--root", str(board)])
    assert exc.value.code == 1


def test_committed_leaderboards_are_what_their_records_produce():
    root = REPO / "leaderboards"
    if not (root / "results").is_dir():
        pytest.skip("no leaderboards/results in this checkout")
    assert check(root) == [], "run `flowvla-bench leaderboard build` and commit the result"


def test_generic_board_builds_alone_and_pages_above_claim_their_records(tmp_path):
    write(tmp_path, "a.jsonl", [episode("bc", "libero_spatial", 0, i, True) for i in range(3)]
          + [episode("bc", "libero_spatial", 0, i, False, sweep="mine") for i in range(3, 6)])
    mine = leaderboard.Pages(text=lambda records, df, episodes: {"mine.md": str(len(records))},
                             claims=lambda r: r.get("sweep") == "mine")
    plain = leaderboard.render(leaderboard.load_results(tmp_path)[0])
    assert "ablations.md" not in plain and "mine.md" not in plain
    assert "3/6" in plain["libero.md"] or "50.0%" in plain["libero.md"]
    claimed = leaderboard.render(leaderboard.load_results(tmp_path)[0], (mine,))
    assert claimed["mine.md"] == "6", "a page gets every record"
    assert "100.0%" in claimed["libero.md"], "the generic tables leave claimed records out"
    leaderboard.build(tmp_path, (mine,))
    assert (tmp_path / "mine.md").read_text() == "6" and leaderboard.check(tmp_path, (mine,)) == []


def test_ablation_page_pairs_the_modes_of_one_study_and_keeps_claimed_arms_off_libero(tmp_path):
    arm = {"data_hash": "d1", "train_config": "mini", "checkpoint_hash": "c"}

    def arms(agent, mode, step, wins, seed=0, **kw):  # 10 states of task 0: first `wins` solved
        return [episode(agent, "libero_spatial", 0, i, i < wins, train_mode=mode,
                        train_step=step, train_seed=seed,
                        **{**arm, "checkpoint_hash": f"{agent}{step}"}, **kw)
                for i in range(10)]

    write(tmp_path, "full.jsonl", arms("flowvla-dart", "full", 10000, 8))
    write(tmp_path, "arms.jsonl", arms("flowvla-dart", "full", 5000, 6, sweep="ablations")
          + arms("flowvla-no-cot", "no_cot", 5000, 2, sweep="ablations"))
    build(tmp_path)
    assert check(tmp_path) == []
    text = (tmp_path / "ablations.md").read_text()
    ten, five = text.split("## Spatial: mini, stage 2 10,000 steps, demos `d1`")[1].split(
        "## Spatial: mini, stage 2 5,000 steps, demos `d1`")
    assert "| full (`flowvla-dart`) | 80.0% [" in ten and "| no CoT | not run |" in ten
    assert "| full (`flowvla-dart`) | 60.0% [" in five
    assert "| no CoT (`flowvla-no-cot`) | 20.0% [" in five and "-40.0 [" in five
    assert ", 10 states, p = 0.12" in five, "4 states better for full, none worse: 2 * 0.5^4"
    assert "needs ≥ 2 seeds per arm" in five
    libero = (tmp_path / "libero.md").read_text()
    assert "80.0% [" in libero and "60.0%" not in libero and "flowvla-no-cot" not in libero, \
        "the claimed 5,000-step arms count on the ablation page only"
    per_seed = (tmp_path / "ablations.csv").read_text().splitlines()
    assert per_seed[0].startswith("suite,states,joint,data_hash,train_config,train_step,"
                                  "train_precision,mode")
    assert len(per_seed) == 4, "one row per (study, mode, seed)"
    write(tmp_path, "seed1.jsonl", arms("flowvla-dart", "full", 5000, 8, 1, sweep="ablations")
          + arms("flowvla-no-cot", "no_cot", 5000, 3, 1, sweep="ablations"))
    build(tmp_path)
    five = (tmp_path / "ablations.md").read_text().split("stage 2 5,000 steps")[1]
    want = ttest_ind([.2, .3], [.6, .8], equal_var=False)
    low, high = (f"{100 * x:+.1f}" for x in want.confidence_interval())
    assert f"| -45.0 [{low}, {high}], 2 / 2 seeds, p = {want.pvalue:.2g} |" in five, \
        "seed rates 60, 80 (full) and 20, 30 (no CoT), Welch's t over them"
    write(tmp_path, "bf16.jsonl", arms("flowvla-dart", "full", 10000, 3, train_precision="bf16"))
    build(tmp_path)
    text = (tmp_path / "ablations.md").read_text()
    assert "## Spatial: mini bf16, stage 2 10,000 steps, demos `d1`" in text
    fp32 = text.split("## Spatial: mini, stage 2 10,000 steps, demos `d1`")[1].split("## ")[0]
    assert "80.0% [" in fp32 and "30.0%" not in fp32, "precisions are separate studies"
