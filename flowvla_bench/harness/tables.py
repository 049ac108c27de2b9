"""Success tables from episode records: 95% Wilson intervals, training seeds, grasp.

A cell is one group of records (e.g. agent x suite). Within a cell each training seed gets
its own success rate and Wilson interval; a cell with several seeds reports the mean and
standard deviation across seeds, and the per-seed rows stay in the CSV. A cell with fewer
than ``min_episodes`` episodes per seed is marked, not hidden.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from flowvla_bench.stats import (
    PairedDifference,
    SeedDifference,
    paired_difference,
    seed_difference,
    wilson_interval,  # re-exported
)

MIN_EPISODES = 20  # per seed; fewer and the cell is marked FEW
FEW = "†"
GROUP_COLUMNS = ("agent", "suite", "task_index", "task", "variant", "factor")
NO_VARIANT = "none"  # the default scene (no domain shift); SimplerEnv's visual matching


def records_frame(records: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """Records as a DataFrame with the columns tables group by filled in."""
    if not records:
        raise ValueError("no episode records to tabulate")
    df = pd.DataFrame.from_records(list(records))
    for col, default in (("train_seed", None), ("grasp", None), ("variant", None),
                         ("task", None)):
        if col not in df:
            df[col] = default
    df = df[df.get("kind", pd.Series("episode", index=df.index)).fillna("episode")
            == "episode"].copy()
    df["variant"] = df["variant"].fillna(NO_VARIANT).astype(str)
    df["factor"] = df["variant"].map(lambda v: v.split("=")[0] if v != NO_VARIANT else v)
    # Seeds are grouped on; None (agents without a training seed) must be a value too.
    df["train_seed"] = df["train_seed"].map(lambda s: "-" if s is None or s != s else str(s))
    df["success"] = df["success"].astype(bool)
    return df


def _seed_rows(df: pd.DataFrame, by: list[str], min_episodes: int) -> pd.DataFrame:
    rows = []
    for keys, g in df.groupby(by + ["train_seed"], sort=True, dropna=False):
        k, n = int(g["success"].sum()), len(g)
        lo, hi = wilson_interval(k, n)
        grasp = g["grasp"].dropna()
        rows.append({**dict(zip(by + ["train_seed"], keys, strict=True)), "n": n,
                     "successes": k, "success": k / n, "ci_low": lo, "ci_high": hi,
                     "grasp": float(grasp.astype(float).mean()) if len(grasp) else np.nan,
                     "few": n < min_episodes})
    return pd.DataFrame(rows)


def success_table(records: Sequence[dict[str, Any]] | pd.DataFrame,
                  by: Sequence[str] = ("agent", "suite"),
                  min_episodes: int = MIN_EPISODES) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(cells, per_seed). ``cells`` has one row per group of ``by``:

    ``n_seeds``, ``n`` (all episodes), ``success`` (the seed mean), ``success_std``
    (across seeds; NaN for one seed), ``ci_low``/``ci_high`` (the Wilson interval of the
    single seed, NaN for several seeds: their CIs are in ``per_seed``), ``grasp`` and
    ``few`` (some seed has fewer than ``min_episodes`` episodes).
    """
    by = list(by)
    bad = [c for c in by if c not in GROUP_COLUMNS]
    if bad:
        raise ValueError(f"cannot group by {bad}; valid: {', '.join(GROUP_COLUMNS)}")
    df = records if isinstance(records, pd.DataFrame) else records_frame(records)
    per_seed = _seed_rows(df, by, min_episodes)
    cells = []
    for keys, g in per_seed.groupby(by, sort=True, dropna=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        one = len(g) == 1
        cells.append({**dict(zip(by, keys, strict=True)), "n_seeds": len(g),
                      "n": int(g["n"].sum()), "successes": int(g["successes"].sum()),
                      "success": float(g["success"].mean()),
                      "success_std": float(g["success"].std(ddof=1)) if not one else np.nan,
                      "ci_low": float(g["ci_low"].iloc[0]) if one else np.nan,
                      "ci_high": float(g["ci_high"].iloc[0]) if one else np.nan,
                      "grasp": float(g["grasp"].mean()) if g["grasp"].notna().any()
                      else np.nan,
                      "few": bool(g["few"].any())})
    return pd.DataFrame(cells), per_seed


def format_cell(row: pd.Series | dict[str, Any], with_n: bool = True) -> str:
    """``62.0% [48.2, 74.1] n=50`` for one seed; ``61.3 ± 4.2% (3 seeds) n=150`` for many."""
    if row["n_seeds"] > 1:
        text = f"{100 * row['success']:.1f} ± {100 * row['success_std']:.1f}% " \
               f"({row['n_seeds']} seeds)"
    else:
        text = f"{100 * row['success']:.1f}% [{100 * row['ci_low']:.1f}, " \
               f"{100 * row['ci_high']:.1f}]"
    if with_n:
        text += f" n={row['n']}"
    return text + (f" {FEW}" if row["few"] else "")


def format_grasp(row: pd.Series | dict[str, Any]) -> str:
    g = row.get("grasp", np.nan)
    return "—" if g is None or g != g else f"{100 * g:.1f}%"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table (no tabulate dependency; cells are already strings)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


def display_frame(cells: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    """The cells as strings: group columns, success (with CI or ± std), n, grasp."""
    out = cells[list(by)].astype(str).copy()
    out["success (95% Wilson CI)"] = [format_cell(r, with_n=False) for _, r in cells.iterrows()]
    out["n"] = cells["n"].astype(int).astype(str)
    if cells["grasp"].notna().any():
        out["grasp"] = [format_grasp(r) for _, r in cells.iterrows()]
    return out


def to_markdown(cells: pd.DataFrame, by: Sequence[str],
                min_episodes: int = MIN_EPISODES) -> str:
    shown = display_frame(cells, by)
    text = markdown_table(list(shown.columns), shown.values.tolist())
    if cells["few"].any():
        text += f"\n\n{FEW} fewer than {min_episodes} episodes (per seed) in this cell."
    return text


def to_csv_frame(cells: pd.DataFrame, per_seed: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    """Long CSV: one row per (cell, training seed) with its own CI, then one ``mean`` row
    per cell that has several seeds."""
    seeds = per_seed.assign(row="seed", success_std=np.nan)
    multi = cells[cells["n_seeds"] > 1].assign(row="mean", train_seed="all")
    cols = list(by) + ["row", "train_seed", "n", "successes", "success", "success_std",
                       "ci_low", "ci_high", "grasp", "few"]
    frames = [f for f in (seeds, multi) if len(f)]
    return pd.concat(frames, ignore_index=True).reindex(columns=cols).sort_values(
        list(by) + ["row"], kind="stable").reset_index(drop=True)


STATE_KEY = ["suite", "task_index", "init_state", "variant"]


def _with_state(df: pd.DataFrame) -> pd.DataFrame:
    """``init_state`` filled in (records made before it was named: the trial index)."""
    df["init_state"] = df.get("init_state", df["trial"]).fillna(df["trial"]).astype(int)
    return df


def paired_table(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]],
                 by: Sequence[str] = ("suite",), pair_on: Sequence[str] = ()
                 ) -> list[tuple[tuple, PairedDifference]]:
    """B against A, per group of ``by``, on the (suite, task, initial state, variant) that
    both have episodes of; each side's success at a state is its mean over its episodes
    there (several training seeds, unless ``pair_on`` names ``train_seed``: columns in
    ``pair_on`` split a state into pairs of their own). Groups with no shared state are
    left out."""
    frames = []
    for side, records in (("a", a), ("b", b)):
        df = _with_state(records_frame(records))
        frames.append(df.groupby(list(dict.fromkeys([*STATE_KEY, *pair_on, *by])),
                                 dropna=False)["success"].mean().rename(side))
    joined = pd.concat(frames, axis=1, join="inner").reset_index()
    if joined.empty:
        raise ValueError("the two sets of records share no (suite, task, initial state, "
                         "variant): a paired comparison needs both agents on the same states")
    return [(key if isinstance(key, tuple) else (key,), paired_difference(g["a"], g["b"]))
            for key, g in joined.groupby(list(by), sort=True)]


def seed_table(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]) -> SeedDifference:
    """B against A over training seeds: each seed's success rate on the (suite, task, initial
    state, variant) that both sides have episodes of, compared by ``seed_difference``."""
    frames = [_with_state(records_frame(r)) for r in (a, b)]
    shared = frames[0][STATE_KEY].drop_duplicates().merge(frames[1][STATE_KEY].drop_duplicates())
    if shared.empty:
        raise ValueError("the two sets of records share no (suite, task, initial state, "
                         "variant): a comparison needs both sides on the same states")
    rates = [df.merge(shared).groupby("train_seed")["success"].mean()
             for df in frames]
    return seed_difference(*rates)


def paired_markdown(rows: list[tuple[tuple, PairedDifference]], by: Sequence[str],
                    names: tuple[str, str]) -> str:
    a, b = names
    header = [*by, "states", a, b, f"{b} − {a} (95% paired CI)", f"{b} better",
              f"{a} better", "p (sign test)"]
    body = [[*map(str, key), str(r.n), f"{100 * r.a:.1f}%", f"{100 * r.b:.1f}%",
             f"{100 * r.diff:+.1f} [{100 * r.ci_low:+.1f}, {100 * r.ci_high:+.1f}]",
             str(r.b_better), str(r.a_better), f"{r.p_value:.3g}"] for key, r in rows]
    return markdown_table(header, body)


def robustness_table(records: Sequence[dict[str, Any]], by: Sequence[str] = ("agent", "suite")
                     ) -> list[tuple[tuple, PairedDifference]]:
    """The robustness protocol's comparison (``envs/protocols.py``): per group of ``by``,
    each axis and each of its levels against the base scene, paired over the same (task,
    initial state, training seed). Keys are ``(*by, axis, level)``; level ``"all"`` is the
    axis as a whole (each pair's mean over the axis's levels). Levels without records, or
    without base-scene records on the same states, are left out."""
    from flowvla_bench.envs.protocols import protocol_variants

    df = records_frame(records)
    base = df[df["variant"] == NO_VARIANT].to_dict("records")
    rows = []
    for axis, variants in protocol_variants("robustness").items():
        present = [v for v in variants if v and (df["variant"] == v).any()]
        if not base or not present:
            continue
        groups = [("all", present)] if len(present) > 1 else []
        for level, chosen in groups + [(v.partition("=")[2], [v]) for v in present]:
            side = df[df["variant"].isin(chosen)].assign(variant=NO_VARIANT)  # pairs with base
            try:
                pairs = paired_table(base, side.to_dict("records"), by=by,
                                     pair_on=("train_seed",))
            except ValueError:  # the base never ran these states
                continue
            rows += [((*key, axis, level), r) for key, r in pairs]
    return sorted(rows, key=lambda row: tuple(map(str, row[0][:len(by)])))  # stable


def robustness_markdown(rows: list[tuple[tuple, PairedDifference]],
                        by: Sequence[str] = ("agent", "suite")) -> str:
    return ("Robustness: each axis (all its levels) and level against the base scene, paired "
            "over the same (task, initial state, training seed); 95% paired bootstrap CI, "
            "sign test (exact McNemar).\n\n"
            + paired_markdown(rows, [*by, "axis", "level"], ("base", "perturbed")))
