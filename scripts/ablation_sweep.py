"""FlowVLA ablations (paper Q4): full / no CoT / no flow loss / grouped, over training seeds.

For every mode and seed: stage 1 (world model) in that mode, stage 2 (policy) from it, then
the harness on the stage-2 checkpoint. The records go to
``<out>/ablations/<suite>/results/``, and ``ablations.md`` (mean ± std across seeds) and
``episodes.csv`` (each seed's Wilson interval) are rebuilt from them with the leaderboard's
own code. ``--publish leaderboards`` copies the records into ``leaderboards/results/`` and
rebuilds the leaderboard. Rerunning the command resumes: finished stages and recorded
episodes are skipped (see ``flowvla_bench/experiments/sweeps.py``).

    python scripts/ablation_sweep.py --suite libero_long --seeds 0 1 2 --config mini
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.experiments import sweeps
from flowvla_bench.experiments.pages import ABLATION_SWEEP, PAPER_PAGES
from flowvla_bench.harness.leaderboard import load_results, render

MODES = ("full", "no_cot", "no_flow_loss", "grouped")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sweeps.add_budget_args(p)
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    p.add_argument("--publish", metavar="LEADERBOARD",
                   help="also copy the records into LEADERBOARD/results and rebuild it")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args = parse_args(argv)
    budget = sweeps.budget_from_args(args)
    command = sweeps.command_line()
    root = Path(args.out)
    board = root / "ablations" / budget.suite  # a leaderboard-shaped folder of its own
    results = board / "results"

    # 1. every (mode, seed) cell: train both stages, evaluate the final policy
    for seed in args.seeds:
        for mode in args.modes:
            cell = sweeps.Cell(mode, seed)
            stage2 = sweeps.train_cell(budget, cell, root)
            out = results / f"ablation-sweep_{cell.agent}_{budget.suite}.jsonl"
            records = sweeps.evaluate(budget, cell, stage2 / "last", out, command,
                                      sweep=ABLATION_SWEEP)
            print(f"{cell.name}: {sum(r['success'] for r in records)}/{len(records)} successes")

    # 2. the table, from every record of this sweep (mean ± std across seeds)
    records, problems = load_results(board)
    if problems:
        raise ValueError("; ".join(problems))
    pages = render(records, (PAPER_PAGES,))
    for name in ("ablations.md", "episodes.csv"):
        sweeps.write_text(board / name, pages[name])
    print(f"\n{board / 'ablations.md'} ({len(records)} records; {budget.statement()}):\n")
    print(pages["ablations.md"].split("\n\n")[3])
    if args.publish:
        for path in sweeps.publish(results, Path(args.publish)):
            print(f"wrote {path}")


if __name__ == "__main__":
    exit_on_bad_input(main)
