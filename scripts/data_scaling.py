"""Closed-loop success against demos per task: one point per trained checkpoint.

Each ``--arm NAME DEMOS GLOB`` names a recipe, its demos per task and the evaluation
records of its trainings (``flowvla-bench run`` JSONL; one point per checkpoint hash, so
one file may hold several seeds). Prints each checkpoint's success with its 95% Wilson
interval and each arm's mean, and plots them.

    python scripts/data_scaling.py --arm clean 50 'docs/runs/bc_v2_data/clean50_*.jsonl' \
        --arm clean 100 'docs/runs/bc_v2_data/clean100_*.jsonl' --png docs/bc_spatial_data.png
"""

from __future__ import annotations

import argparse
import glob

import matplotlib
import pandas as pd

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.harness.results import read_records
from flowvla_bench.harness.tables import wilson_interval

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def points(arms: list[tuple[str, str, str]]) -> pd.DataFrame:
    """One row per (arm, checkpoint): successes, episodes, rate and its Wilson interval."""
    rows = []
    for name, demos, pattern in arms:
        files = sorted(glob.glob(pattern))
        if not files:
            raise ValueError(f"--arm {name} {demos}: no files match {pattern!r}")
        for path in files:
            df = pd.DataFrame(read_records(path).records)
            for ckpt, g in df.groupby("checkpoint_hash"):
                k, n = int(g["success"].sum()), len(g)
                lo, hi = wilson_interval(k, n)
                rows.append({"arm": name, "demos_per_task": int(demos), "file": path,
                             "checkpoint_hash": ckpt, "train_seed": g["train_seed"].iloc[0],
                             "successes": k, "n": n, "success": k / n, "ci_low": lo,
                             "ci_high": hi})
    return pd.DataFrame(rows)


def plot(df: pd.DataFrame, path: str, title: str) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for i, (arm, g) in enumerate(df.groupby("arm", sort=False)):
        offset = (i - 0.5) * 3  # arms at the same demo count side by side
        x = g["demos_per_task"] + offset
        ax.errorbar(x, 100 * g["success"], yerr=[100 * (g["success"] - g["ci_low"]),
                                                 100 * (g["ci_high"] - g["success"])],
                    fmt="o", alpha=0.6, capsize=2, label=f"{arm} (one checkpoint each)")
        mean = g.groupby("demos_per_task")["success"].mean()
        ax.plot(mean.index + offset, 100 * mean.values, "-", color=f"C{i}")
    ticks = sorted(df["demos_per_task"].unique())
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.set_xlabel("demos per task")
    ax.set_ylabel("success (%), 95% Wilson")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--arm", nargs=3, action="append", required=True,
                   metavar=("NAME", "DEMOS", "GLOB"), help="repeatable")
    p.add_argument("--png", help="write the plot here")
    p.add_argument("--title", default="BC on LiberoSpatial: success against demos per task")
    args = p.parse_args(argv)
    for name, demos, _ in args.arm:
        if not demos.isdigit() or int(demos) < 1:
            raise ValueError(f"--arm {name}: DEMOS must be a positive integer, got {demos!r}")
    df = points(args.arm)
    shown = df.assign(success=(100 * df["success"]).round(1), ci_low=(100 * df["ci_low"]).round(1),
                      ci_high=(100 * df["ci_high"]).round(1))
    print(shown.drop(columns="file").to_string(index=False))
    summary = df.groupby(["arm", "demos_per_task"], sort=False)["success"].agg(
        ["mean", "std", "count"])
    summary[["mean", "std"]] = (100 * summary[["mean", "std"]]).round(1)
    print("\nmean and std (points) per arm and demo count, over checkpoints:")
    print(summary.to_string())
    if args.png:
        plot(df, args.png, args.title)
        print(f"\nwrote {args.png}")


if __name__ == "__main__":
    exit_on_bad_input(main)
