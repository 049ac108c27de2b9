"""Q1 LIBERO, trained jointly: one FlowVLA checkpoint per mode and seed, trained on the demos
of all four LIBERO-style suites at once (as UniVLA and the paper train), then evaluated on
every suite.

The records go to ``<out>/joint/results/joint_<agent>_<suite>.jsonl``. Each carries
``train_suites`` (from the checkpoint), so the leaderboard puts them in rows of their own,
``<agent> (joint)``, beside the agents trained on one suite. ``--publish leaderboards``
copies them into ``leaderboards/results/`` and rebuilds ``libero.md``. Rerunning the
command resumes: finished stages and recorded episodes are skipped
(``flowvla_bench/experiments/sweeps.py``).

    python scripts/joint_sweep.py --data data/train/libero_spatial data/train/libero_object \\
        data/train/libero_goal data/train/libero_long --vq ckpt/vq-mini-joint \\
        --fast ckpt/fast-libero-joint --modes full no_cot --seeds 0 --trials 10

The Simpler-style table (Q1 Simpler) is the same sweep on those four suites, trained on
their base scenes and evaluated under both of SimplerEnv's protocols:

    python scripts/joint_sweep.py --suites simpler_spoon_on_towel simpler_carrot_on_plate \
        simpler_stack_block simpler_eggplant_in_basket --data data/train/simpler_* \
        --protocols visual_matching variant_aggregation --trials 8 --trial-stride 3 ...

(``--trial-stride 3``: 8 of each task's 24 grid episodes, spread over the grid.)
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.envs.protocols import PROTOCOLS, protocols_variants
from flowvla_bench.experiments import sweeps
from flowvla_bench.harness.leaderboard import LIBERO_SUITES

MODES = ("full", "no_cot", "no_flow_loss", "grouped")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sweeps.add_budget_args(p, default_out="runs/sweeps_joint", suite=False)
    p.add_argument("--suites", nargs="+", default=list(LIBERO_SUITES),
                   help="the suites evaluated (default: the four LIBERO-style suites)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    p.add_argument("--modes", nargs="+", default=["full", "no_cot"], choices=MODES)
    p.add_argument("--protocols", nargs="+", default=["visual_matching"], choices=PROTOCOLS,
                   help="evaluation protocols (envs/protocols.py): the default scene, and/or "
                        "every level of every variant factor")
    p.add_argument("--publish", metavar="LEADERBOARD",
                   help="also copy the records into LEADERBOARD/results and rebuild it")
    args = p.parse_args(argv)
    if not args.data:
        p.error("--data: give the demo folders of every suite trained on")
    return args


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args = parse_args(argv)
    budgets = [sweeps.budget_from_args(argparse.Namespace(**{**vars(args), "suite": s}))
               for s in args.suites]  # every suite's budget checked before any training
    variants = protocols_variants(args.protocols)
    command = sweeps.command_line()
    root = Path(args.out)
    results = root / "joint" / "results"
    for seed in args.seeds:
        for mode in args.modes:
            cell = sweeps.Cell(mode, seed)
            stage2 = sweeps.train_cell(budgets[0], cell, root)  # the same for every suite
            for budget in budgets:
                out = results / f"joint_{cell.agent}_{budget.suite}.jsonl"
                records = sweeps.evaluate(budget, cell, stage2 / "last", out, command,
                                          sweep="joint", variants=variants)
                print(f"{cell.name} on {budget.suite}: "
                      f"{sum(r['success'] for r in records)}/{len(records)} successes")
    if args.publish:
        for path in sweeps.publish(results, Path(args.publish)):
            print(f"wrote {path}")


if __name__ == "__main__":
    exit_on_bad_input(main)
