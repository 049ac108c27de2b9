"""The FlowVLA paper's leaderboard pages: ablations (Q4), world model (Q2) and convergence
(Q3), added to ``flowvla-bench leaderboard build`` and ``check`` as ``PAPER_PAGES``.

World-model records (``kind = "world_model"``, written by ``flowvla-bench
eval-world-model``) hold ``agent``, ``suite``, ``metric`` (one of ``WORLD_MODEL_METRICS``),
``horizon``, ``value``, ``n``, ``train_seed``, plus provenance. Convergence records are
episode records with ``sweep = "convergence"``: evaluations of intermediate checkpoints,
which only ``convergence.md`` counts.
"""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd

from flowvla_bench.experiments import convergence
from flowvla_bench.harness.leaderboard import (
    CELL_NOTE,
    HEADER,
    LIBERO_SUITES,
    NOT_RUN,
    Pages,
    cells_by,
    few_note,
    page,
    provenance_section,
)
from flowvla_bench.harness.tables import format_cell, format_grasp, markdown_table

# Agent spec names of the paper's ablations (Q4), in table order.
ABLATIONS = {"flowvla": "full", "flowvla-no-cot": "no CoT",
             "flowvla-no-flow-loss": "no flow loss", "flowvla-grouped": "grouped"}
WORLD_MODEL_AGENTS = {"flowvla": "FlowVLA", "flowvla-no-cot": "no CoT (UniVLA-style)",
                      "flowvla-no-flow-loss": "no flow loss (flow tokens unsupervised)",
                      "copy-last-frame": "reference: copy v_t, zero flow",
                      "vq-reconstruction": "reference: tokenizer round trip (ceiling)"}
WORLD_MODEL_METRICS = {"flow_epe": "flow EPE (px) ↓", "psnr": "PSNR (dB) ↑", "ssim": "SSIM ↑"}


def ablations_md(df: pd.DataFrame, records: list[dict]) -> str:
    df = df[df["agent"].isin(list(ABLATIONS))] if len(df) else df
    suites = sorted(df["suite"].unique()) if len(df) else list(LIBERO_SUITES)
    cells = cells_by(df, ["agent", "suite"])

    def rows(fmt: Callable[[pd.Series], str]) -> list[list[str]]:
        return [[f"{label} (`{a}`)", *[fmt(cells[(a, s)]) if (a, s) in cells else NOT_RUN
                                       for s in suites]] for a, label in ABLATIONS.items()]

    body = (markdown_table(["variant", *suites], rows(format_cell)) + few_note(cells)
            + "\n\n### Grasp (partial success)\n\nThe share of the same episodes in which "
            "the target object was grasped at some step.\n\n"
            + markdown_table(["variant", *suites], rows(format_grasp)))
    intro = ("FlowVLA ablations (paper Q4): the full model against no visual CoT, no flow "
             "loss, and the grouped sequence, trained on the same data. " + CELL_NOTE)
    return page("Ablations", intro, body, records)


def _seed_cell(g: pd.DataFrame) -> str:
    seed = g["train_seed"].map(str)  # astype(str) would turn None into NaN, a dropped key
    per_seed = g.groupby(seed)["value"].mean()
    n = int(g.groupby(seed)["n"].max().sum())
    if len(per_seed) > 1:
        return f"{per_seed.mean():.3f} ± {per_seed.std(ddof=1):.3f} ({len(per_seed)} seeds) n={n}"
    return f"{per_seed.iloc[0]:.3f} n={n}"


def world_model_md(wm: pd.DataFrame, records: list[dict]) -> str:
    suites = sorted(wm["suite"].unique()) if len(wm) else ["libero_long"]
    last = int(wm["horizon"].max()) if len(wm) else 5
    cols = [(m, h) for m in WORLD_MODEL_METRICS for h in (1, last)]
    rows = []
    for s in suites:
        for a, label in WORLD_MODEL_AGENTS.items():
            row = [s, label]
            for m, h in cols:
                g = wm[(wm["suite"] == s) & (wm["agent"] == a) & (wm["metric"] == m)
                       & (wm["horizon"] == h)] if len(wm) else wm
                row.append(_seed_cell(g) if len(g) else NOT_RUN)
            rows.append(row)
    header = [f"{WORLD_MODEL_METRICS[m]} h={h}" for m, h in cols]
    body = markdown_table(["suite", "model", *header], rows)
    intro = ("World-model quality (paper Q2): open-loop rollouts from a real first keyframe of "
             "held-out demos. Flow end-point error against the exact simulator flow (native "
             "resolution; no CoT predicts no flow, so its flow is DIS between its predicted "
             "frames), next-frame PSNR and SSIM at the tokenizer's resolution, one keyframe "
             f"ahead (h=1) and {last} ahead (the drift). n is the number of rollouts. No "
             "flow loss still emits flow tokens, which its training never scored; the grouped "
             "sequence has no per-step v_t -> f_t -> v_{t+1} order to roll out, so it has no "
             "row.")
    return page("World model", intro, body, records)


def is_convergence(record: dict) -> bool:
    return record.get("sweep") == convergence.SWEEP


def paper_text(records: list[dict], df: pd.DataFrame, episodes: list[dict]) -> dict[str, str]:
    wm_records = [r for r in records if r.get("kind") == "world_model"]
    wm = pd.DataFrame.from_records(wm_records) if wm_records else pd.DataFrame(
        columns=["agent", "suite", "metric", "horizon", "value", "n", "train_seed"])
    conv = [r for r in records if is_convergence(r)]
    out = {"ablations.md": ablations_md(df, [r for r in episodes if r["agent"] in ABLATIONS]),
           "world_model.md": world_model_md(wm, wm_records)}
    out["convergence.md"], out["convergence.csv"] = convergence.page(
        conv, HEADER, provenance_section(conv))
    return out


def paper_images(records: list[dict]) -> dict[str, bytes]:
    conv = [r for r in records if is_convergence(r)]
    if not conv:
        return {}
    suites = ", ".join(sorted({r["suite"] for r in conv}))
    return {"convergence.png": convergence.plot(convergence.curves(conv),
                                                f"{suites}: stage-2 step (paper Q3)")}


PAPER_PAGES = Pages(text=paper_text, images=paper_images, claims=is_convergence)
