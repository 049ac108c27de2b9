"""The FlowVLA paper's leaderboard pages: ablations (Q4), world model (Q2) and convergence
(Q3), added to ``flowvla-bench leaderboard build`` and ``check`` as ``PAPER_PAGES``.

World-model records (``kind = "world_model"``, written by ``flowvla-bench
eval-world-model``) hold ``agent``, ``suite``, ``metric`` (one of ``WORLD_MODEL_METRICS``),
``horizon``, ``value``, ``n``, ``train_seed``, plus provenance. Convergence records are
episode records with ``sweep = "convergence"``: evaluations of intermediate checkpoints,
which only ``convergence.md`` counts.
"""

from __future__ import annotations

import pandas as pd

from flowvla_bench.experiments import convergence
from flowvla_bench.harness.leaderboard import (
    CELL_NOTE,
    HEADER,
    JOINT,
    LIBERO_SUITES,
    NOT_RUN,
    Pages,
    few_note,
    is_joint,
    page,
    provenance_section,
    states_label,
)
from flowvla_bench.harness.tables import (
    format_cell,
    format_grasp,
    markdown_table,
    paired_table,
    records_frame,
    seed_table,
    success_table,
    to_csv_frame,
)

# The paper's ablations (Q4) by training mode, in table order.
MODE_LABELS = {"full": "full", "no_cot": "no CoT", "no_flow_loss": "no flow loss",
               "grouped": "grouped"}
ABLATION_SWEEP = "ablations"
WORLD_MODEL_AGENTS = {"flowvla": "FlowVLA", "flowvla-no-cot": "no CoT (UniVLA-style)",
                      "flowvla-no-flow-loss": "no flow loss (flow tokens unsupervised)",
                      "copy-last-frame": "reference: copy v_t, zero flow",
                      "vq-reconstruction": "reference: tokenizer round trip (ceiling)"}
WORLD_MODEL_METRICS = {"flow_epe": "flow EPE (px) ↓", "psnr": "PSNR (dB) ↑", "ssim": "SSIM ↑"}


def ablation_arm(record: dict) -> bool:
    """An episode of a FlowVLA training whose mode, size and step its record names (the
    checkpoint's provenance), in the default scene: an arm of some ablation study."""
    return (record.get("kind", "episode") == "episode" and record.get("variant") is None
            and record.get("train_mode") in MODE_LABELS and record.get("train_step") is not None
            and not is_convergence(record))


def claimed_by_ablations(record: dict) -> bool:
    """Arms kept off the generic tables (the sweeps', and arms a later recipe superseded
    there): only the ablation page counts them."""
    return record.get("sweep") == ABLATION_SWEEP


def study_of(record: dict) -> tuple:
    """Trainings that differ only in mode: same suite, initial states, demos, size, steps and
    precision (records made before they named it: fp32)."""
    return (record["suite"], states_label(record), is_joint(record), record.get("data_hash"),
            record.get("train_config"), int(record["train_step"]),
            record.get("train_precision") or "fp32")


def _study_order(key: tuple) -> tuple:
    suite, states, joint, _, _, step, precision = key
    return (list(LIBERO_SUITES).index(suite) if suite in LIBERO_SUITES else len(LIBERO_SUITES),
            suite, bool(states), states, joint, -step, precision)


STUDY_COLUMNS = ["suite", "states", "joint", "data_hash", "train_config", "train_step",
                 "train_precision"]


def _study_cells(arms: list[dict]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(cells, per_seed) of a study, one cell per mode (in the ``agent`` column)."""
    df = records_frame(arms)
    df["agent"] = df["train_mode"]
    return success_table(df, by=["agent"])


def _against_full(full: list[dict], arm: list[dict], mode: str) -> tuple[str, str]:
    """The arm's success minus full's: paired over states, and over training seeds."""
    if mode == "full" or not full:
        return "—", "—"
    try:
        (_, d), = paired_table(full, arm)
    except ValueError:  # no shared state
        return "no shared states", "no shared states"
    paired = (f"{100 * d.diff:+.1f} [{100 * d.ci_low:+.1f}, {100 * d.ci_high:+.1f}], "
              f"{d.n} states, p = {d.p_value:.2g}")
    try:
        s = seed_table(full, arm)
    except ValueError:  # fewer than two seeds on a side
        return paired, "needs ≥ 2 seeds per arm"
    return paired, (f"{100 * s.diff:+.1f} [{100 * s.ci_low:+.1f}, {100 * s.ci_high:+.1f}], "
                    f"{s.seeds_a} / {s.seeds_b} seeds, p = {s.p_value:.2g}")


def _study_md(key: tuple, arms: list[dict], cells: pd.DataFrame) -> str:
    suite, states, joint, data, config, step, precision = key
    title = " ".join(filter(None, [LIBERO_SUITES.get(suite, suite), JOINT * joint, states]))
    by_mode = {m: [r for r in arms if r["train_mode"] == m] for m in MODE_LABELS}
    cell_of = {row["agent"]: row for _, row in cells.iterrows()}
    rows = []
    for mode, label in MODE_LABELS.items():
        recs = by_mode[mode]
        if not recs:
            rows.append([label, *[NOT_RUN] * 4])
            continue
        agents = ", ".join(f"`{a}`" for a in sorted({r["agent"] for r in recs}))
        rows.append([f"{label} ({agents})", format_cell(cell_of[mode]),
                     format_grasp(cell_of[mode]), *_against_full(by_mode["full"], recs, mode)])
    size = config if precision == "fp32" else f"{config} {precision}"
    return (f"## {title}: {size}, stage 2 {step:,} steps, demos `{data}`\n\n"
            + markdown_table(["variant", "success", "grasp", "− full (95% paired CI)",
                              "− full over seeds (95% Welch CI)"], rows)
            + few_note(cell_of))


def ablations_page(records: list[dict]) -> tuple[str, str]:
    """``ablations.md`` and ``ablations.csv`` (per training seed, with its own interval)."""
    arms = [r for r in records if ablation_arm(r)]
    studies: dict[tuple, list[dict]] = {}
    for r in arms:
        studies.setdefault(study_of(r), []).append(r)
    sections, frames = [], []
    for key in sorted(studies, key=_study_order):
        cells, per_seed = _study_cells(studies[key])
        sections.append(_study_md(key, studies[key], cells))
        frames.append(to_csv_frame(cells, per_seed, ["agent"]).rename(columns={"agent": "mode"})
                      .assign(**dict(zip(STUDY_COLUMNS, key, strict=True))))
    body = "\n\n".join(sections) or f"{NOT_RUN}: no FlowVLA records name their mode and step yet."
    csv = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=[*STUDY_COLUMNS, "mode"])
    csv = csv[[*STUDY_COLUMNS, *[c for c in csv.columns if c not in STUDY_COLUMNS]]]
    intro = ("FlowVLA ablations (paper Q4): the full model against no visual CoT, no flow "
             "loss, and the grouped sequence. A study is the trainings that differ only in "
             "mode: the same suite, initial states, demos (data hash), size, stage-2 steps and "
             "precision, as each record's checkpoint provenance says. The last two columns are "
             "the arm's success minus full's on the (task, initial state) pairs both ran. "
             "The paired one averages each side over its training seeds at each state, with "
             "a bootstrap interval over those states and a sign-test p: it holds the trained "
             "models fixed. The one over seeds takes each seed's success rate on those "
             "states and compares the two sets of seeds with Welch's t-test: it holds the "
             "spread between trainings of one recipe, and is the one that says whether a "
             "recipe is better. "
             + CELL_NOTE.replace("`episodes.csv`", "`ablations.csv`"))
    return (page("Ablations", intro, body, arms),
            csv.to_csv(index=False, float_format="%.6g"))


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
    out = {"world_model.md": world_model_md(wm, wm_records)}
    out["ablations.md"], out["ablations.csv"] = ablations_page(records)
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


PAPER_PAGES = Pages(text=paper_text, images=paper_images,
                    claims=lambda r: is_convergence(r) or claimed_by_ablations(r))
