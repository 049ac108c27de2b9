"""Convergence and data efficiency (paper Q3): success vs training step, FlowVLA against
no-CoT, at each fraction of the demos.

For every mode (full, no_cot), data fraction and seed: stage 1 and stage 2 on the first
``ceil(F * n)`` demos of each task, stage 2 saving a ``step_N`` checkpoint every
``--eval-every`` steps; then the harness on every one of them. From the records:
``convergence.csv`` (one row per curve and step, Wilson interval per seed, mean ± std
across seeds), ``convergence.png`` (success vs step, as in the paper's figure) and
``convergence.md``, which gives for each fraction the step at which each curve first
reaches the other's peak (the paper: FlowVLA reaches the no-CoT peak in about a third of
the steps). Grasp (the object held at any step) gets the same curves and table: where
success is near zero it is the signal left. Rerunning the command resumes (see
``flowvla_bench/harness/sweeps.py``).

    python scripts/convergence_sweep.py --suite libero_long --fractions 1.0 0.5 --eval-every 100
"""

from __future__ import annotations

import argparse
import io
import logging
from pathlib import Path

import pandas as pd

from flowvla_bench.harness import sweeps
from flowvla_bench.harness.results import load_records
from flowvla_bench.harness.tables import markdown_table, wilson_interval

MODES = {"full": "FlowVLA", "no_cot": "no CoT"}  # the curve compared, then its baseline


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sweeps.add_budget_args(p)
    p.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.5],
                   help="fractions of each task's demos")
    p.add_argument("--eval-every", type=int, default=100,
                   help="evaluate a stage-2 checkpoint every N steps")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    args = p.parse_args(argv)
    if args.eval_every < 1:
        p.error(f"--eval-every must be >= 1, got {args.eval_every}")
    bad = [f for f in args.fractions if not 0 < f <= 1]
    if bad:
        p.error(f"--fractions must be in (0, 1], got {bad}")
    return args


METRICS = {"success": "success rate (%)", "grasp": "grasp rate (%)"}


def curves(records: list[dict]) -> pd.DataFrame:
    """One row per (mode, fraction, seed, step) with success and grasp rates and the
    success's Wilson interval, then one ``seed = mean`` row per (mode, fraction, step)
    with the mean and std over the seeds."""
    df = pd.DataFrame.from_records(records)
    rows = []
    for (mode, frac, seed, step), g in df.groupby(
            ["train_mode", "data_fraction", "train_seed", "train_step"], sort=True):
        k, n = int(g["success"].sum()), len(g)
        lo, hi = wilson_interval(k, n)
        rows.append({"mode": mode, "data_fraction": frac, "seed": str(seed), "step": step,
                     "n": n, "successes": k, "success": k / n, "success_std": float("nan"),
                     "ci_low": lo, "ci_high": hi, "grasps": int(g["grasp"].sum()),
                     "grasp": float(g["grasp"].mean()), "grasp_std": float("nan")})
    per_seed = pd.DataFrame(rows)
    means = []
    for (mode, frac, step), g in per_seed.groupby(["mode", "data_fraction", "step"]):
        row = {"mode": mode, "data_fraction": frac, "seed": "mean", "step": step,
               "n": int(g["n"].sum()), "successes": int(g["successes"].sum()),
               "grasps": int(g["grasps"].sum()), "ci_low": float("nan"),
               "ci_high": float("nan"), "seeds": len(g)}
        for metric in METRICS:
            row[metric] = float(g[metric].mean())
            row[f"{metric}_std"] = float(g[metric].std(ddof=1)) if len(g) > 1 else float("nan")
        means.append(row)
    return pd.concat([per_seed, pd.DataFrame(means)], ignore_index=True).sort_values(
        ["data_fraction", "mode", "seed", "step"], ascending=[False, True, True, True],
        kind="stable").reset_index(drop=True)


def plot(table: pd.DataFrame, path: Path, title: str) -> None:
    try:
        import matplotlib
    except ImportError as exc:
        raise SystemExit(f"{path.name} needs matplotlib (pip install matplotlib); the CSV "
                         "is written, and rerunning after the install redoes only the plot"
                         ) from exc

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean = table[table["seed"] == "mean"]
    fig, axes = plt.subplots(1, len(METRICS), figsize=(11, 4.2), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (metric, ylabel) in zip(axes, METRICS.items(), strict=True):
        for i, frac in enumerate(sorted(mean["data_fraction"].unique(), reverse=True)):
            colour = colours[i % len(colours)]
            for mode, label in MODES.items():
                c = mean[(mean["mode"] == mode) & (mean["data_fraction"] == frac)]
                if not len(c):
                    continue
                seeds = table[(table["mode"] == mode) & (table["data_fraction"] == frac)
                              & (table["seed"] != "mean")]
                ax.plot(c["step"], 100 * c[metric], color=colour,
                        linestyle="-" if mode == "full" else "--", marker="o", markersize=3,
                        label=f"{label}, {100 * frac:g}% data")
                if metric == "success" and seeds["seed"].nunique() == 1:  # its Wilson band
                    low, high = seeds["ci_low"], seeds["ci_high"]
                else:
                    std = c[f"{metric}_std"].fillna(0)
                    low, high = c[metric] - std, c[metric] + std
                ax.fill_between(c["step"], 100 * low, 100 * high, color=colour, alpha=0.12)
        ax.set_xlabel("stage-2 training step")
        ax.set_ylabel(ylabel)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    sweeps.write_text(path, buf.getvalue())


def peaks(table: pd.DataFrame, metric: str = "success") -> list[sweeps.Reach]:
    """For each fraction: FlowVLA reaching the no-CoT peak of ``metric``, and no-CoT
    reaching FlowVLA's."""
    mean = table[table["seed"] == "mean"]
    out = []
    for frac in sorted(mean["data_fraction"].unique(), reverse=True):
        c = {m: mean[(mean["mode"] == m) & (mean["data_fraction"] == frac)] for m in MODES}
        if any(not len(v) for v in c.values()):
            continue
        (a, la), (b, lb) = MODES.items()
        tag = f" ({100 * frac:g}% data)"
        out.append(sweeps.reach_peak(la + tag, c[a]["step"], c[a][metric], lb + tag,
                                     c[b]["step"], c[b][metric]))
        out.append(sweeps.reach_peak(lb + tag, c[b]["step"], c[b][metric], la + tag,
                                     c[a]["step"], c[a][metric]))
    return out


def reach_table(reaches: list[sweeps.Reach]) -> str:
    rows = [[r.curve, r.target, f"{100 * r.target_peak:.1f}% at step {r.target_peak_step}",
             "never" if r.step is None else str(r.step),
             "—" if r.ratio is None else f"{r.ratio:.2f}"] for r in reaches]
    return markdown_table(["curve", "reaches the peak of", "that peak", "at step", "ratio"],
                          rows) if rows else "not run: no pair of curves yet."


def report(table: pd.DataFrame, records: list[dict], statement: str) -> str:
    prov = sweeps.records_summary(records)
    lines = ["# Convergence (paper Q3)", "",
             "Generated by `scripts/convergence_sweep.py` from the records in `results/`. "
             "Each rate is the mean over training seeds at each evaluated stage-2 step; "
             "\"reaches\" means at or above the other curve's peak; the ratio is that step "
             "over the step of the other curve's own peak. A peak of 0% is reached "
             "trivially.", "", f"Budget: {statement}.", "", "## Success", "",
             reach_table(peaks(table, "success")), "", "## Grasp", "",
             "The object held at any step of the episode.", "",
             reach_table(peaks(table, "grasp")), "", "## How these numbers were produced",
             ""]
    lines += [f"- {k}: " + ", ".join(f"`{v}`" for v in vals) for k, vals in prov.items()]
    lines.append(f"- records: {len(records)}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args = parse_args(argv)
    budget = sweeps.budget_from_args(args)
    command = sweeps.command_line()
    root = Path(args.out)
    here = root / "convergence" / budget.suite
    results = here / "results"

    # 1. every curve: train both stages (stage 2 keeps a step_N checkpoint every
    #    --eval-every steps), then evaluate each of those checkpoints
    for seed in args.seeds:
        for frac in args.fractions:
            for mode in MODES:
                cell = sweeps.Cell(mode, seed, frac)
                stage2 = sweeps.train_cell(budget, cell, root, eval_every=args.eval_every)
                for ckpt in sweeps.step_checkpoints(stage2, budget.steps(2), args.eval_every):
                    records = sweeps.evaluate(
                        budget, cell, ckpt,
                        results / f"{cell.agent}_frac{frac:g}_{budget.suite}.jsonl",
                        command, sweep="convergence")
                    print(f"{cell.name} {ckpt.name}: "
                          f"{sum(r['success'] for r in records)}/{len(records)} successes")

    # 2. CSV, PNG and the peak-reaching report, from every record of this sweep
    records = load_records(sorted(results.glob("*.jsonl")))
    table = curves(records)
    sweeps.write_text(here / "convergence.csv",
                      table.to_csv(index=False, float_format="%.6g"))
    plot(table, here / "convergence.png",
         f"{budget.suite}: success vs stage-2 step\n{budget.statement()}")
    text = report(table, records, budget.statement())
    sweeps.write_text(here / "convergence.md", text)
    print(f"\nwrote {here}/convergence.csv, convergence.png, convergence.md\n")
    print(text.split("## How")[0])


if __name__ == "__main__":
    main()
