"""Training curves of one or more runs, from what they already wrote: the held-out loss and
the closed-loop success of evaluated checkpoints, both against training wall time.

Each ``--run LABEL=DIR`` is a training folder (its ``log.jsonl``: train rows with
``seconds``, val rows with ``loss_<kind>``). Each ``--success LABEL@STEP=RECORDS`` is a
records file of ``flowvla-bench run`` on that run's checkpoint at STEP; the point is
plotted at the training time up to STEP, with its 95% Wilson interval. Nothing is
evaluated here: run the checkpoints first. Writes a PNG and a CSV of the success points.

    python scripts/training_curve.py --loss action \
        --run 5k=runs/fv-S-fymix/full/stage2 --run 10k=runs/fv-S-fymix10k/full/stage2 \
        --success 5k@5000=runs/eval/fv-dart-fymix-S-s0/flowvla-dart_libero_spatial.jsonl \
        --png docs/flowvla_spatial_learning_curve.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import pandas as pd

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.harness.tables import wilson_interval
from flowvla_bench.models.trainer import read_log, train_seconds

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _pair(text: str, sep: str, what: str) -> tuple[str, str]:
    left, found, right = text.partition(sep)
    if not found or not left or not right:
        raise ValueError(f"{what} {text!r}: expected LEFT{sep}RIGHT")
    return left, right


def minutes_at(run: Path) -> pd.Series:
    """Training minutes up to each step, summed from the run's train rows."""
    seconds = train_seconds(run)
    if not seconds:
        raise ValueError(f"{run}: log.jsonl has no train rows")
    return pd.Series(seconds) / 60


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    p.add_argument("--success", action="append", default=[], metavar="LABEL@STEP=RECORDS")
    p.add_argument("--loss", default="action", help="the val loss_<kind> to plot")
    p.add_argument("--png", required=True, type=Path)
    p.add_argument("--title", default="")
    args = p.parse_args(argv)
    runs = dict(_pair(r, "=", "--run") for r in args.run)
    minutes = {label: minutes_at(Path(d)) for label, d in runs.items()}
    points = []
    for item in args.success:
        key, records = _pair(item, "=", "--success")
        label, step = _pair(key, "@", "--success")
        if label not in runs:
            raise ValueError(f"--success {item!r}: no --run labelled {label!r}; "
                             f"valid: {', '.join(runs)}")
        episodes = pd.read_json(records, lines=True)
        episodes = episodes[episodes["kind"] == "episode"]
        wins, n = int(episodes["success"].sum()), len(episodes)
        lo, hi = wilson_interval(wins, n)
        points.append({"run": label, "step": int(step),
                       "train_minutes": float(minutes[label].loc[:int(step)].iloc[-1]),
                       "n": n, "successes": wins, "success": wins / n, "ci_low": lo,
                       "ci_high": hi, "grasp": float(episodes["grasp"].mean()),
                       "records": records})
    fig, (ax_loss, ax_success) = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, (label, d) in enumerate(runs.items()):  # one colour per run in both panels
        val = pd.DataFrame([r for r in read_log(Path(d)) if r["kind"] == "val"])
        ax_loss.plot(minutes[label].reindex(val["step"]).values, val[f"loss_{args.loss}"],
                     label=label, color=f"C{i}")
        mine = [q for q in points if q["run"] == label]
        if mine:
            frame = pd.DataFrame(mine).sort_values("train_minutes")
            err = [100 * (frame.success - frame.ci_low), 100 * (frame.ci_high - frame.success)]
            ax_success.errorbar(frame.train_minutes, 100 * frame.success, yerr=err, fmt="o-",
                                capsize=3, label=label, color=f"C{i}")
    ax_loss.set(xlabel="training wall time (min)", ylabel=f"held-out {args.loss} CE")
    ax_success.set(xlabel="training wall time (min)", ylabel="success % (95% Wilson)",
                   ylim=(0, 100), xlim=(0, None))
    for ax in (ax_loss, ax_success):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(args.title)
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=120)
    table = pd.DataFrame(points)
    table.to_csv(args.png.with_suffix(".csv"), index=False)
    print(table.drop(columns="records").to_string(index=False))


if __name__ == "__main__":
    exit_on_bad_input(main)
