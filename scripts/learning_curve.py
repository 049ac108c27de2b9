"""Learning curve of one baseline training run: closed-loop success against training wall time.

Every kept checkpoint of the run (``<run>/step_<N>``, written with ``train-baseline
--keep-every N``) and ``<run>/last`` is evaluated with the harness on the same fixed
initial states (trial ``i`` = state ``i``); the x axis is the training wall time up to that
step, summed from the run's ``log.jsonl``. Writes the records (``<out>/<checkpoint>.jsonl``,
resumable like ``flowvla-bench run``), a CSV and a PNG with 95% Wilson intervals.

    python scripts/learning_curve.py --run runs/bc-spatial --agent bc --suite libero_spatial \
        --trials 5 --png docs/bc_spatial_learning_curve.png
"""

from __future__ import annotations

import argparse
import json
import logging
import re
from pathlib import Path

import matplotlib
import pandas as pd

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.envs.suites import get_suite
from flowvla_bench.experiments.sweeps import command_line
from flowvla_bench.harness.agent import load_spec
from flowvla_bench.harness.runner import RunConfig, run
from flowvla_bench.harness.tables import wilson_interval
from flowvla_bench.models.trainer import train_seconds

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(step, folder) of every kept checkpoint and ``last``, by step."""
    found = {int(m.group(1)): p for p in run_dir.glob("step_*")
             if (m := re.fullmatch(r"step_(\d+)", p.name)) and p.is_dir()}
    last = run_dir / "last"
    if (last / "config.json").is_file():
        found.setdefault(int(json.loads((last / "config.json").read_text())["step"]), last)
    if not found:
        raise ValueError(f"{run_dir}: no step_<N> or last checkpoint (train with "
                         "flowvla-bench train-baseline --keep-every N)")
    return sorted(found.items())


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, type=Path, help="a train-baseline --out folder")
    p.add_argument("--agent", required=True, help="agent spec (agents/<name>.toml)")
    p.add_argument("--suite", required=True)
    p.add_argument("--trials", type=int, default=5, help="trials per task (states 0..N-1)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, help="records folder (default <run>/curve)")
    p.add_argument("--png", type=Path, help="the plot (default <out>/learning_curve.png)")
    args = p.parse_args(argv)
    suite = get_suite(args.suite)
    out = args.out or args.run / "curve"
    seconds = train_seconds(args.run)
    rows = []
    for step, folder in checkpoints(args.run):
        spec = load_spec(args.agent, checkpoint=str(folder))
        records = run(RunConfig(spec=spec, suite=suite.name,
                                tasks=list(range(len(suite.task_names))), trials=args.trials,
                                workers=args.workers, out=out / f"step_{step}.jsonl",
                                command=command_line(), extra={"train_step": step}))
        wins, n = sum(bool(r["success"]) for r in records), len(records)
        lo, hi = wilson_interval(wins, n)
        rows.append({"step": step, "train_minutes": float(seconds.get(step, float("nan"))) / 60,
                     "n": n, "successes": wins, "success": wins / n, "ci_low": lo,
                     "ci_high": hi, "grasp": sum(bool(r["grasp"]) for r in records) / n})
        logging.info("step %d: %d/%d", step, wins, n)
    frame = pd.DataFrame(rows)
    frame.to_csv(out / "learning_curve.csv", index=False)
    print(frame.to_string(index=False))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(frame.train_minutes, 100 * frame.success, "o-", label="success")
    ax.fill_between(frame.train_minutes, 100 * frame.ci_low, 100 * frame.ci_high, alpha=0.2)
    ax.plot(frame.train_minutes, 100 * frame.grasp, "s--", alpha=0.6, label="grasp")
    ax.set(xlabel="training wall time (min)", ylabel="%", ylim=(0, 100),
           title=f"{args.agent} on {suite.name}: {args.trials} trials x "
                 f"{len(suite.task_names)} tasks per point")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    png = args.png or out / "learning_curve.png"
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


if __name__ == "__main__":
    exit_on_bad_input(main)
