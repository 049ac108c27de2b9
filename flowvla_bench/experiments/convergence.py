"""Convergence and data efficiency (paper Q3): success and grasp against the stage-2 training
step, FlowVLA against no CoT, at each fraction of the demos.

The records are episode records with ``sweep = "convergence"`` (``scripts/convergence_sweep.py``
writes them: one evaluation per saved stage-2 step). ``curves`` turns them into one row per
(suite, mode, fraction, seed, step) plus the mean over seeds; ``page`` gives the Markdown
report and the CSV that ``leaderboards/`` keeps, ``plot`` the PNG. For each fraction the
report gives the step at which each curve first reaches the other's peak: the paper says
FlowVLA reaches the no-CoT peak in about a third of the steps.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from flowvla_bench.harness.tables import markdown_table
from flowvla_bench.stats import wilson_interval

SWEEP = "convergence"
MODES = {"full": "FlowVLA", "no_cot": "no CoT"}  # the curve compared, then its baseline
METRICS = {"success": "success rate (%)", "grasp": "grasp rate (%)"}
COLUMNS = ["suite", "mode", "data_fraction", "seed", "step", "n", "successes", "success",
           "success_std", "ci_low", "ci_high", "grasps", "grasp", "grasp_std", "seeds"]


@dataclass(frozen=True)
class Reach:
    """When curve ``curve`` first reaches the peak of curve ``target``."""

    curve: str
    target: str
    target_peak: float
    target_peak_step: int  # the first step at which the target attains its peak
    step: int | None  # the first step of ``curve`` at or above that peak (None: never)
    ratio: float | None = field(default=None)  # step / target_peak_step


def _curve(steps: Sequence[int], values: Sequence[float]) -> list[tuple[int, float]]:
    if len(steps) != len(values):
        raise ValueError(f"a curve needs one value per step: {len(steps)} steps, "
                         f"{len(values)} values")
    if not len(steps):
        raise ValueError("an empty curve has no peak")
    points = sorted(zip((int(s) for s in steps), (float(v) for v in values), strict=True))
    if len({s for s, _ in points}) < len(points):
        raise ValueError(f"a curve has repeated steps: {sorted(s for s, _ in points)}")
    return points


def peak(steps: Sequence[int], values: Sequence[float]) -> tuple[int, float]:
    """(step, value) of the curve's maximum; the earliest step on a tie."""
    points = _curve(steps, values)
    best = max(v for _, v in points)
    return next(s for s, v in points if v == best), best


def first_step_reaching(steps: Sequence[int], values: Sequence[float],
                        target: float) -> int | None:
    """The first step whose value is at least ``target`` (None if the curve never does)."""
    return next((s for s, v in _curve(steps, values) if v >= target), None)


def reach_peak(curve: str, steps: Sequence[int], values: Sequence[float], target: str,
               target_steps: Sequence[int], target_values: Sequence[float]) -> Reach:
    """The step at which ``curve`` first reaches ``target``'s peak, and that step as a
    fraction of the step at which ``target`` itself got there (the paper: FlowVLA reaches
    the no-CoT peak in about a third of the steps, a ratio of ~0.33)."""
    peak_step, peak_value = peak(target_steps, target_values)
    step = first_step_reaching(steps, values, peak_value)
    return Reach(curve, target, peak_value, peak_step, step,
                 None if step is None else step / peak_step)


def curves(records: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per (suite, mode, fraction, seed, step) with success and grasp rates and the
    success's Wilson interval, then one ``seed = mean`` row per (suite, mode, fraction,
    step) with the mean and std over the seeds."""
    if not records:
        return pd.DataFrame(columns=COLUMNS)
    df = pd.DataFrame.from_records(records)
    rows = []
    for (suite, mode, frac, seed, step), g in df.groupby(
            ["suite", "train_mode", "data_fraction", "train_seed", "train_step"], sort=True):
        k, n = int(g["success"].sum()), len(g)
        lo, hi = wilson_interval(k, n)
        rows.append({"suite": suite, "mode": mode, "data_fraction": frac, "seed": str(seed),
                     "step": step, "n": n, "successes": k, "success": k / n,
                     "success_std": float("nan"), "ci_low": lo, "ci_high": hi,
                     "grasps": int(g["grasp"].sum()), "grasp": float(g["grasp"].mean()),
                     "grasp_std": float("nan"), "seeds": 1})
    per_seed = pd.DataFrame(rows)
    means = []
    for (suite, mode, frac, step), g in per_seed.groupby(
            ["suite", "mode", "data_fraction", "step"]):
        row = {"suite": suite, "mode": mode, "data_fraction": frac, "seed": "mean",
               "step": step, "n": int(g["n"].sum()), "successes": int(g["successes"].sum()),
               "grasps": int(g["grasps"].sum()), "ci_low": float("nan"),
               "ci_high": float("nan"), "seeds": len(g)}
        for metric in METRICS:
            row[metric] = float(g[metric].mean())
            row[f"{metric}_std"] = float(g[metric].std(ddof=1)) if len(g) > 1 else float("nan")
        means.append(row)
    return pd.concat([per_seed, pd.DataFrame(means)], ignore_index=True)[COLUMNS].sort_values(
        ["suite", "data_fraction", "mode", "seed", "step"],
        ascending=[True, False, True, True, True], kind="stable").reset_index(drop=True)


def peaks(table: pd.DataFrame, metric: str = "success") -> list[Reach]:
    """For each suite and fraction: FlowVLA reaching the no-CoT peak of ``metric``, and
    no CoT reaching FlowVLA's."""
    mean = table[table["seed"] == "mean"]
    out = []
    for suite in sorted(mean["suite"].unique()):
        for frac in sorted(mean[mean["suite"] == suite]["data_fraction"].unique(),
                           reverse=True):
            c = {m: mean[(mean["suite"] == suite) & (mean["mode"] == m)
                          & (mean["data_fraction"] == frac)] for m in MODES}
            if any(not len(v) for v in c.values()):
                continue
            (a, la), (b, lb) = MODES.items()
            tag = f" ({suite}, {100 * frac:g}% data)"
            out.append(reach_peak(la + tag, c[a]["step"], c[a][metric], lb + tag,
                                  c[b]["step"], c[b][metric]))
            out.append(reach_peak(lb + tag, c[b]["step"], c[b][metric], la + tag,
                                  c[a]["step"], c[a][metric]))
    return out


def reach_table(reaches: list[Reach]) -> str:
    rows = [[r.curve, r.target, f"{100 * r.target_peak:.1f}% at step {r.target_peak_step}",
             "never" if r.step is None else str(r.step),
             "—" if r.ratio is None else f"{r.ratio:.2f}"] for r in reaches]
    return markdown_table(["curve", "reaches the peak of", "that peak", "at step", "ratio"],
                          rows) if rows else "not run: no pair of curves yet."


def curve_table(table: pd.DataFrame) -> str:
    """Every evaluated point (mean over seeds): success and grasp with their counts."""
    mean = table[table["seed"] == "mean"]
    if not len(mean):
        return "not run: no convergence records yet."
    rows = [[r.suite, MODES.get(r.mode, r.mode), f"{100 * r.data_fraction:g}%", str(r.step),
             f"{100 * r.success:.1f}% ({r.successes}/{r.n})",
             f"{100 * r.grasp:.1f}% ({r.grasps}/{r.n})", str(r.seeds)]
            for r in mean.itertuples()]
    return markdown_table(["suite", "curve", "demos", "stage-2 step", "success", "grasp",
                           "seeds"], rows)


def page(records: list[dict[str, Any]], header: str, provenance: str) -> tuple[str, str]:
    """(Markdown report, CSV) of the convergence records."""
    table = curves(records)
    budgets = sorted({str(r["budget"]) for r in records if r.get("budget")})
    lines = ["# Convergence (paper Q3)", "", header, "",
             "Success and grasp (the object held at any step) against the stage-2 training "
             "step, FlowVLA against no CoT, at each fraction of the demos (the first "
             "fraction of each task's demos). Each rate is the mean over training seeds; "
             "\"reaches\" means at or above the other curve's peak, and the ratio is that "
             "step over the step of the other curve's own peak (the paper: FlowVLA reaches "
             "the no-CoT peak in about a third of the steps). A peak of 0% is reached "
             "trivially. The curves are `convergence.png`, the numbers `convergence.csv`.",
             ""]
    lines += [f"Budget: {b}." for b in budgets] + ([""] if budgets else [])
    lines += ["## Curves", "", curve_table(table), "", "## Success: steps to the other's peak",
              "", reach_table(peaks(table, "success")), "",
              "## Grasp: steps to the other's peak", "", reach_table(peaks(table, "grasp")), "",
              provenance]
    return "\n".join(lines) + "\n", table.to_csv(index=False, float_format="%.6g")


def plot(table: pd.DataFrame, title: str) -> bytes:
    """PNG of success and grasp against step, one colour per fraction, FlowVLA solid and
    no CoT dashed; the band is the Wilson interval (one seed) or ± std (several)."""
    try:
        import matplotlib
    except ImportError as exc:
        raise SystemExit("convergence.png needs matplotlib (pip install matplotlib); the CSV "
                         "is written, and rerunning after the install redoes only the plot"
                         ) from exc

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean = table[table["seed"] == "mean"]
    fig, axes = plt.subplots(1, len(METRICS), figsize=(11, 4.2), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    curves_ = sorted({(s, f) for s, f in zip(mean["suite"], mean["data_fraction"],
                                             strict=True)}, key=lambda sf: (sf[0], -sf[1]))
    for ax, (metric, ylabel) in zip(axes, METRICS.items(), strict=True):
        top = 0.0
        for i, (suite, frac) in enumerate(curves_):
            colour = colours[i % len(colours)]
            for mode, label in MODES.items():
                pick = ((table["suite"] == suite) & (table["mode"] == mode)
                        & (table["data_fraction"] == frac))
                c, seeds = mean[pick[mean.index]], table[pick & (table["seed"] != "mean")]
                if not len(c):
                    continue
                name = f"{label}, {100 * frac:g}% data" + (f" ({suite})" if len(
                    {s for s, _ in curves_}) > 1 else "")
                ax.plot(c["step"], 100 * c[metric], color=colour, marker="o", markersize=3,
                        linestyle="-" if mode == "full" else "--", label=name)
                if metric == "success" and seeds["seed"].nunique() == 1:
                    low, high = seeds["ci_low"], seeds["ci_high"]
                else:
                    std = c[f"{metric}_std"].fillna(0)
                    low, high = c[metric] - std, c[metric] + std
                ax.fill_between(c["step"], 100 * low, 100 * high, color=colour, alpha=0.12)
                top = max(top, float(high.max()))
        ax.set_xlabel("stage-2 training step")
        ax.set_ylabel(ylabel)
        ax.set_ylim(-1, min(100.0, max(10.0, 115 * top)))  # low rates stay readable
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
