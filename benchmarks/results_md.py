"""Render ``benchmarks/results/*.json`` into ``benchmarks/RESULTS.md`` (never edit it by hand).

    python benchmarks/results_md.py
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS, OUT = HERE / "results", HERE / "RESULTS.md"


def _machine(m: dict) -> str:
    load = m.get("load_avg_start", [0, 0, 0])
    end = m.get("load_avg_end", [float("nan")])
    return (f"_{m.get('date', '?')}, git `{m.get('git_sha', '?')}`, {m.get('cpu', '?')}, "
            f"{m.get('cores', '?')} cores, torch {m.get('torch', '?')}, mujoco "
            f"{m.get('mujoco', '?')}, MUJOCO_GL={m.get('mujoco_gl')}; load average "
            f"{load[0]:.1f} at start, {end[0]:.1f} at end (2 cores: above 2 means "
            f"contention)._")


def _verdict(value: float, goal: float, higher_is_better: bool) -> str:
    met = value >= goal if higher_is_better else value <= goal
    return "**met**" if met else "**missed**"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in rows)]


def _round_ratios(r: dict) -> list[str]:
    """Stock against the default, round by round: the two cases run back to back, so a
    slow spell of the shared host weighs on both, where the best of rounds may pair a
    fast spell of one with a slow spell of the other."""
    ratios = [s["ms_per_step"] / o["ms_per_step"]
              for s, o in zip(r["runs"]["stock_cams"], r["runs"]["ours_hull"], strict=True)]
    return [f"- Round by round (stock, then ours, back to back): "
            f"{', '.join(f'{x:.1f}x' for x in ratios)} wall; median "
            f"{statistics.median(ratios):.1f}x."]


def _paired(r: dict) -> list[str]:
    if "paired" not in r:
        return []
    p = r["paired"]
    wall, cpu = p["ms_per_step"], p["cpu_ms_per_step"]
    return [f"- Paired, stock and ours alive side by side and timed in {p['pairs']} alternating "
            f"pairs of ~1 s segments ({p['steps_per_segment']['stock_cams']} and "
            f"{p['steps_per_segment']['ours_hull']} steps): median **{wall['median']:.1f}x** "
            f"wall (quartiles {wall['quartiles'][0]:.1f}-{wall['quartiles'][1]:.1f}x), "
            f"{cpu['median']:.1f}x CPU."]


def env_section(r: dict) -> list[str]:
    t = r["target"]
    rows = [[x["env"], f"{x['steps_per_s']:.1f}", f"{x['ms_per_step']:.2f}",
             f"{x['cpu_ms_per_step']:.2f}", f"{x['vs_stock']:.2f}x", f"{x['vs_stock_cpu']:.2f}x"]
            for x in r["rows"]]
    by = {x["case"]: x for x in r["rows"]}
    low, phys = by["ours_hull"], by["ours_physics"]
    rend = dict(r["render_ms"])
    both = rend.pop("render_both_cpu_ms")
    rend.pop("render_both_ms")
    alone = sum(v for k, v in rend.items() if k.endswith("_cpu_ms"))
    cams = f"{both:.2f} drawn together, {alone:.2f} one by one"
    lines = [f"## Environment throughput (`env_throughput.py`, {r['size']}² cameras)", "",
             _machine(r["machine"]), "",
             *_table(["env", "steps/s", "ms/step (wall)", "ms/step (CPU)", "vs stock (wall)",
                      "vs stock (CPU)"], rows), "",
             f"- Target: {t['what']}: **{t['ratio']:.1f}x** wall, {t['ratio_cpu']:.1f}x CPU "
             f"(goal {t['goal']:.0f}x): {_verdict(t['ratio'], t['goal'], True)} on wall time, "
             f"{_verdict(t['ratio_cpu'], t['goal'], True)} on CPU time (all the "
             "measuring process's threads, llvmpipe's render threads among them: where "
             "CPU exceeds wall, the renderer ran on both cores; contention inflates it less).",
             *_round_ratios(r), *_paired(r),
             f"- Physics only: {phys['cpu_ms_per_step']:.2f} ms CPU per step against "
             f"{by['raw_mj_step']['cpu_ms_per_step']:.2f} ms for raw `mj_step` on the same "
             f"model ({phys['cpu_ms_per_step'] / by['raw_mj_step']['cpu_ms_per_step']:.2f}x the "
             f"limit); robosuite's own controller path costs "
             f"{by['ours_physics_robosuite']['cpu_ms_per_step']:.2f} ms.",
             f"- Where a camera step goes (CPU ms): physics {phys['cpu_ms_per_step']:.2f}, "
             f"both renders {cams} (" + ", ".join(
                 f"{k[7:-7]} {v:.2f}" for k, v in rend.items() if k.endswith("_cpu_ms"))
             + f"); measured total {low['cpu_ms_per_step']:.2f}.", ""]
    return lines


def eval_section(r: dict) -> list[str]:
    rows = [[x["agent"], str(x["workers"]), str(x["episodes"]), f"{x['mean_steps']:.0f}",
             f"{x['success']:.2f}", f"{x['run_ep_per_h']:.0f}", f"{x['steady_ep_per_h']:.0f}",
             f"{x['ms_per_env_step']:.1f}", f"{x['cpu_ms_per_env_step']:.1f}",
             f"{x['projected_protocol_min']:.0f}", f"{x['cpu_projected_protocol_min']:.0f}"]
            for x in r["rows"]]
    lines = [f"## Evaluation throughput (`eval_throughput.py`, {r['suite']})", "",
             _machine(r["machine"]), "", f"FlowVLA-mini checkpoint: `{r['checkpoint']}`.", "",
             *_table(["agent", "workers", "episodes", "mean steps", "success", "ep/h (run)",
                      "ep/h (steady)", "ms / env step", "CPU ms / env step",
                      "40x50 protocol, wall (min)", "40x50 protocol, CPU on 2 idle cores (min)"],
                     rows),
             ""]
    if r.get("target"):
        t = r["target"]
        lines.append(f"- Target: {t['what']}: **{t['projected_min']:.0f} min** from wall time "
                     f"with {t['workers']} worker(s) on this loaded box: "
                     f"{_verdict(t['projected_min'], t['goal'], False)}; "
                     f"**{t['cpu_projected_min']:.0f} min** from CPU time on 2 idle cores: "
                     f"{_verdict(t['cpu_projected_min'], t['goal'], False)}.")
        best = min((x for x in r["rows"] if x["agent"] == "flowvla"),
                   key=lambda x: x["projected_protocol_min"])
        f, p = best["step_fraction"], r["protocol"]
        if f < 1:  # episodes that succeed end early: what an agent that never does costs
            scale = sum(p["noop_steps"] + lim for lim in p["limits"].values()) / sum(
                p["noop_steps"] + f * lim for lim in p["limits"].values())
            lines.append(f"  Its episodes used {f:.0%} of the step limit (some succeeded and "
                         f"ended early); an agent that never succeeds runs every episode to "
                         f"its limit: {t['projected_min'] * scale:.0f} min wall, "
                         f"{t['cpu_projected_min'] * scale:.0f} min CPU at the same rates.")
    cpu = {x["agent"]: x.get("cpu_ms_per_env_step") for x in r["rows"]}
    if cpu.get("flowvla") and cpu.get("random"):
        lines.append(f"- Where FlowVLA-mini's {cpu['flowvla']:.1f} CPU ms per env step go: "
                     f"{cpu['random']:.1f} ms is the env without cameras (the random agent's "
                     f"cost), {cpu['flowvla'] - cpu['random']:.1f} ms the agent's chunks and "
                     "the keyframe renders of the cameras it reads (agentview alone for "
                     "this checkpoint), once per chunk of 10 steps.")
    if r.get("flowvla_worker"):
        w = r["flowvla_worker"]
        lines.append(f"- Peak RSS of one eval worker with the FlowVLA-mini agent: "
                     f"**{w['peak_rss_mb']:.0f} MiB** (goal 1536 MiB): "
                     f"{_verdict(w['peak_rss_mb'], 1536, False)}; "
                     f"{w['rss_after_agent_load_mb']:.0f} MiB after loading the agent.")
    return lines + [""]


def train_section(r: dict) -> list[str]:
    rows = [[x["config"], str(x["stage"]), str(x["threads"]), x.get("precision", "fp32"),
             f"{x['tokens_per_step']:.0f}", f"{x['tokens_per_s']:.0f}", f"{x['s_per_step']:.2f}",
             f"{x['startup_s']:.0f}", f"{x['peak_rss_mb']:.0f}"] for x in r["rows"]]
    lines = ["## Training throughput (`train_throughput.py`)", "", _machine(r["machine"]), "",
             *_table(["config", "stage", "threads", "precision", "tokens / step", "tokens / s",
                      "s / step", "start-up (s)", "peak RSS (MiB)"], rows), ""]
    p = r.get("mini_projection")
    if not p:
        return lines
    # records from before precisions were compared: one fp32 projection
    by = p.get("by_precision") or {"fp32": {"minutes": p["minutes"], "threads": p["threads"]}}
    for precision, q in by.items():
        verdict = f"here {_verdict(q['minutes'], p['goal_min'], False)}"
        if "minutes_idle_core" in q:  # the same steps at this run's CPU time per step
            verdict += (f"; about {q['minutes_idle_core']:.0f} min projected to an idle core "
                        f"(CPU time): {_verdict(q['minutes_idle_core'], p['goal_min'], False)}")
        lines.append(f"- One mini stage 1 + stage 2 ({p['steps_per_stage']} steps each, "
                     f"{precision}, best thread count per stage {q['threads']}): "
                     f"**{q['minutes']:.0f} min** here (goal {p['goal_min']:.0f}): {verdict}.")
    lines.append(f"- Peak RSS of mini training: **{p['peak_rss_mb']:.0f} MiB** (goal "
                 f"{p['rss_goal_mb']} MiB): {_verdict(p['peak_rss_mb'], p['rss_goal_mb'], False)}.")
    return lines + [""]


def latency_section(r: dict) -> list[str]:
    rows = [[x["config"], f"{x['params_m']:.2f}M", x["decoder"], str(x["history"]),
             str(x["context_tokens"]), str(x["threads"]), f"{x['ms_per_chunk']:.1f}",
             f"{x['cpu_ms_per_chunk']:.1f}", f"{x['best_cpu_ms_per_chunk']:.1f}"
             if "best_cpu_ms_per_chunk" in x else "-", f"{x['cpu_ms_per_token']:.2f}",
             f"{x['vq_encode_cpu_ms']:.1f}", f"{x['one_token_chunk_cpu_ms']:.1f}",
             f"{x['peak_rss_mb']:.0f}"] for x in r["rows"]]
    lines = [f"## Inference latency (`inference_latency.py`, {r['tokens_per_chunk']} tokens "
             "per chunk)", "", _machine(r["machine"]), "",
             *_table(["config", "params", "decoder", "history", "context tokens", "threads",
                      "ms / chunk (wall)", "ms / chunk (CPU)", "fastest chunk (CPU)",
                      "ms / token (CPU)",
                      "VQ encode (CPU ms)", "1-token chunk (CPU ms)", "peak RSS (MiB)"], rows),
             ""]
    t = r.get("target")
    if t:
        best = (f" (the fastest of the {r['repeats']} repeats: {t['best_cpu_ms']:.1f})"
                if "best_cpu_ms" in t else "")
        lines.append(f"- Target: {t['what']}: **{t['ms']:.1f} ms** wall, {t['cpu_ms']:.1f} ms "
                     f"CPU{best}: {_verdict(t['cpu_ms'], t['goal'], False)}.")
    by = {(x["config"], x["decoder"], x["threads"]): x for x in r["rows"]}
    bf16 = by.get(("mini", "lean-bf16", 1))
    if t and bf16:
        lines.append(f"- With bf16 prefill (`prefill=\"bf16\"`, not the default): "
                     f"**{bf16['ms_per_chunk']:.1f} ms** wall, {bf16['cpu_ms_per_chunk']:.1f} "
                     f"ms CPU: {_verdict(bf16['cpu_ms_per_chunk'], t['goal'], False)}.")
    g = r.get("bf16_prefill")
    if g:
        e = g["expert_error"]
        lines.append(f"- bf16 against fp32 prefill on the trained `{g['checkpoint']}`, side by "
                     f"side on the first demo of each `{g['data']}` task ({g['chunks']} "
                     f"chunks): the same tokens in {g['same_chunks']:.0%} of chunks and at "
                     f"{g['same_tokens']:.0%} of token positions; the executed actions differ "
                     f"by {g['action_diff']:.4f} on average, where their error against the "
                     f"expert is {e['fp32']:.4f} (fp32) and {e['bf16']:.4f} (bf16). With the "
                     f"trained model's own chunk lengths: {g['ms_per_chunk']['fp32']:.1f} "
                     f"(fp32) and {g['ms_per_chunk']['bf16']:.1f} (bf16) CPU ms per chunk.")
    for cfg in ("tiny", "mini"):
        for decoder in ("lean", "lean-bf16"):
            x = by.get((cfg, decoder, 1))
            if not x:
                continue
            prefill = x["one_token_chunk_cpu_ms"] - x["vq_encode_cpu_ms"]
            decode = x["cpu_ms_per_token"] * (x["tokens"] - 1)
            lines.append(f"- {cfg} ({decoder}, CPU ms): VQ encode {x['vq_encode_cpu_ms']:.1f} "
                         f"+ prefill of {x['context_tokens']} context tokens and the first "
                         f"token {prefill:.1f} + {x['tokens'] - 1} more tokens {decode:.1f}.")
        x = by.get((cfg, "lean", 1))
        if x and "token_ops" in x:
            share = x["token_matmul_cpu_ms"] / x["token_cpu_ms"]
            lines.append(f"- {cfg} (lean): one decode step is {x['token_ops']} torch ops in "
                         f"{x['token_cpu_ms']:.2f} CPU ms; its matmuls alone (the same one-row "
                         f"products) take {x['token_matmul_cpu_ms']:.2f} ms ({share:.0%}).")
    for cfg in ("tiny", "mini"):
        lean, hf = by.get((cfg, "lean", 1)), by.get((cfg, "hf", 1))
        if lean and hf:
            chunk = hf["cpu_ms_per_chunk"] / lean["cpu_ms_per_chunk"]
            token = hf["cpu_ms_per_token"] / max(lean["cpu_ms_per_token"], 1e-9)
            lines.append(f"- {cfg}: the lean decoder is {chunk:.1f}x faster per chunk than "
                         f"HF's modules (CPU time), {token:.1f}x per token.")
    return lines + [""]


def profile_section(r: dict) -> list[str]:
    lines = ["## Profiles (`profile_hotspots.py`, pyinstrument)", "", _machine(r["machine"]), ""]
    for name, prof in r["profiles"].items():
        lines += [f"### {name}", "", f"{prof['calls']} calls, {prof['ms_per_call']:.1f} ms "
                  "each (wall, under the load above); share of samples by function:", "",
                  *_table(["function", "share"], [[f"`{f}`", f"{s:.0%}"]
                                                  for f, s in prof["top"]]), ""]
    return lines


def render_section(r: dict) -> list[str]:
    by = {(x["size"], x["tessellation"]): x["cameras"] for x in r["runs"]}
    cams = list(r["runs"][0]["cameras"])
    def cell(size: int, c: str) -> str:
        full, coarse = by[size, "full"][c]["cpu_ms"], by[size, "coarse"][c]["cpu_ms"]
        return f"{full:.2f} / {coarse:.2f} ({full / coarse:.2f}x)"

    rows = [[str(size), *(cell(size, c) for c in cams)] for size in sorted({s for s, _ in by})]
    lines = ["## Render cost (`render_cost.py`)", "", _machine(r["machine"]), "",
             *_table(["size", *(f"{c}: full / coarse tessellation, CPU ms" for c in cams)], rows),
             ""]
    size, fid = r["parts_size"], r["fidelity"]
    for c in cams:
        row = by[size, "coarse"][c]
        saved = ", ".join(f"{p} {row['cpu_ms'] - ms:.2f}" for p, ms in row["hidden_ms"].items()
                          if p != "everything")
        f = fid["cameras"][c]
        tok = ("" if f["token_agreement"] is None else
               f"; a trained VQ tokenizer (`{fid['vq']}`) gives {f['token_agreement']:.1%} of "
               "tokens the same")
        lines += [f"- {c} at {size}², coarse ({row['cpu_ms']:.2f} ms): hiding a part saves "
                  f"(CPU ms) {saved}; an empty frame costs {row['hidden_ms']['everything']:.2f}.",
                  f"  Coarse against full over {fid['frames_compared']} frames of an expert "
                  f"episode: PSNR {f['psnr_db']:.1f} dB (lowest {f['psnr_min_db']:.1f}), body "
                  f"masks agree on {f['mask_agreement']:.2%} of pixels{tok}."]
        low, hull = (r["robot_mesh_cpu_ms"][m][c] for m in ("lowpoly", "hull"))
        lines.append(f"  The robot as its collision meshes / as their convex hulls (the "
                     f"default): {low:.2f} / {hull:.2f} CPU ms ({low / hull:.2f}x), the "
                     "cheapest of the interleaved rounds.")
    return lines + [""]


SECTIONS = {"env_throughput": env_section, "render_cost": render_section,
            "eval_throughput": eval_section,
            "train_throughput": train_section, "inference_latency": latency_section,
            "profile_hotspots": profile_section}


def main() -> None:
    lines = ["# Benchmark results", "",
             "Generated by `python benchmarks/results_md.py` from `benchmarks/results/*.json`; "
             "do not edit. The machine has 2 cores shared with other jobs, so each section "
             "states the load average, and times are given as wall and as CPU time of the "
             "measuring process.", ""]
    for name, render in SECTIONS.items():
        path = RESULTS / f"{name}.json"
        if path.is_file():
            lines += render(json.loads(path.read_text()))
        else:
            lines += [f"## {name}", "", f"_not run yet: python benchmarks/{name}.py_", ""]
    OUT.write_text("\n".join(lines).rstrip() + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
