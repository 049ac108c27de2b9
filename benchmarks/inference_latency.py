"""FlowVLA agent latency: ms per action chunk and per generated token, tiny and mini.

    python benchmarks/inference_latency.py [--fast ckpt/fast-libero_spatial]
        [--vq ckpt/vq-mini] [--data data/libero_spatial] [--repeats 10]
        [--checkpoint runs/.../stage2/last]

Latency does not depend on the weights, so the backbones are random-init checkpoints of
each named size; the VQ and FAST tokenizers are the given ones (random-init VQ mini if
``--vq`` is missing). Every chunk is decoded to exactly ``N`` tokens (``<eoa>`` is masked),
``N`` the mean FAST length of the data's chunks (or ``--tokens``). One chunk = VQ-encode the
128x128 frame + prefill the context after the cached prefix + N decode steps + FAST
decode; per token = (t(N) - t(1)) / (N - 1). The decoders run side by side: ``lean``
(the default, ``LeanLlama``), ``lean`` with ``prefill="bf16"``, and ``hf`` (HF's modules
over ``past_key_values``). Times are medians, as wall time and as this process's CPU time
(contention inflates it far less); the parts (VQ encode, prefill) are timed alone. Each
thread count runs in its own process, where the decoders take turns call by call, so their
ratios hold even while the shared host drifts.

``--checkpoint`` (a trained stage-2 checkpoint) adds what bf16 prefill changes: fp32 and
bf16 agents act side by side on the keyframes of the first demo of every ``--data`` file
(each with its own history, as in an episode), and the record counts the chunks and the
tokens they agree on, the executed actions' difference beside their error against the
expert, and both agents' ms per chunk with the trained model's own chunk lengths.
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from flowvla_bench.harness.agent import checkpoint_hash
from flowvla_bench.models.fast import FASTTokenizer
from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.model import build_model, n_params, save_checkpoint
from flowvla_bench.models.flowvla.policy import FlowVLAPolicy
from flowvla_bench.models.flowvla.vocab import Vocabulary, fit_text_tokenizer
from flowvla_bench.models.vq import VQTokenizer, get_config
from flowvla_bench.provenance import provenance

# decoder name -> FlowVLAPolicy settings
DECODERS = {"lean": {"decoder": "lean"}, "lean-bf16": {"decoder": "lean", "prefill": "bf16"},
            "hf": {"decoder": "hf"}}
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def mean_fast_tokens(fast: FASTTokenizer, data: Path) -> float:
    import h5py

    lengths = []
    for path in sorted(data.glob("*.hdf5")):
        with h5py.File(path) as f:
            for name in f["data"]:
                a = f[f"data/{name}/actions"][()]
                chunks = [a[s:s + fast.chunk] for s in range(0, len(a) - fast.chunk + 1, 10)]
                lengths += [len(t) for t in fast.encode(np.stack(chunks))]
    return float(np.mean(lengths))


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median (wall, CPU) ms per call."""
    fn()  # warm-up
    samples = [sample(fn) for _ in range(repeats)]
    return tuple(statistics.median(x) for x in zip(*samples, strict=True))


def sample(fn) -> tuple[float, float]:
    """(wall, CPU) ms of one call."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return (time.perf_counter() - t) * 1000, (time.process_time() - c) * 1000


def token_anatomy(lean, pos: int, repeats: int) -> dict:
    """What one lean decode step is made of: its count of top-level torch ops, and the CPU
    time of its matmuls alone (the same one-row products, nothing else), against the step."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        lean.forward([5], pos)
    ops = sum(1 for e in prof.events() if e.cpu_parent is None and e.name.startswith("aten::"))
    x = torch.zeros(1, lean.dim)
    weights = [w for layer in lean.layers for w in (layer[1], layer[2], layer[4])] + [lean.head]
    down = [layer[5] for layer in lean.layers]
    h = torch.zeros(1, lean.ff)

    def matmuls():
        for w in weights:
            x @ w
        for w in down:
            h @ w

    step = timed(lambda: lean.forward([5], pos), repeats * 10)
    mm = timed(matmuls, repeats * 10)
    return {"token_ops": ops, "token_cpu_ms": step[1], "token_matmul_cpu_ms": mm[1]}


def measure(ckpt: str, decoders: list[str], threads: int, n_tok: int, repeats: int
            ) -> list[dict]:
    """One agent per decoder in this (fresh) process, timed in turns, so that each repeat
    of every decoder sees the same spell of the shared host: chunk, per-token and per-part
    times, and the process's peak RSS with all of them loaded."""
    from _common import peak_rss_mb

    frame = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    obs = {"agentview_rgb": frame, "eye_in_hand_rgb": frame, "proprio": np.zeros(8)}
    agents = {}
    for decoder in decoders:
        agent = FlowVLAPolicy(checkpoint=Path(ckpt), threads=threads, **DECODERS[decoder])
        agent.min_action_tokens = agent.max_action_tokens = n_tok  # exactly n_tok tokens
        agent.reset(INSTRUCTION, {})
        for _ in range(agent.cfg.history + 1):  # a full history window, as mid-episode
            agent.act(obs)
        agents[decoder] = agent
    # every timed call starts from the same history, so the context never changes
    history = {d: list(agent.history) for d, agent in agents.items()}

    def one_token_chunk(agent) -> None:
        agent.max_action_tokens = 1
        agent.act(obs)
        agent.max_action_tokens = n_tok
    parts = {"chunk": lambda a: a.act(obs), "one": one_token_chunk,
             "vq": lambda a: a._observation(obs)}
    times = {(d, p): [] for d in agents for p in parts}
    for _ in range(repeats):
        for d, agent in agents.items():
            for p, fn in parts.items():
                agent.history = list(history[d])
                times[d, p].append(sample(lambda fn=fn, agent=agent: fn(agent)))
    rows = []
    for d, agent in agents.items():
        (chunk, chunk_cpu), (one, one_cpu), (vq, vq_cpu) = (
            [statistics.median(x) for x in zip(*times[d, p], strict=True)] for p in parts)
        past = agent.history[-(agent.cfg.history - 1):] if agent.cfg.history > 1 else []
        context = len(agent.prefix) + sum(map(len, past)) + agent.vq.tokens_per_image + 3
        anatomy = token_anatomy(agent.lean, context, repeats) if d == "lean" else {}
        rows.append({**anatomy, "decoder": d, "threads": threads, "history": agent.cfg.history,
                     "context_tokens": context, "tokens": n_tok,
                     "ms_per_chunk": chunk, "cpu_ms_per_chunk": chunk_cpu,
                     # the fastest repeat: the chunk on the host's quietest spell
                     "best_cpu_ms_per_chunk": min(c for _, c in times[d, "chunk"]),
                     "ms_per_token": (chunk - one) / max(n_tok - 1, 1),
                     "cpu_ms_per_token": (chunk_cpu - one_cpu) / max(n_tok - 1, 1),
                     "vq_encode_ms": vq, "vq_encode_cpu_ms": vq_cpu,
                     "one_token_chunk_ms": one, "one_token_chunk_cpu_ms": one_cpu,
                     "peak_rss_mb": peak_rss_mb(), "agents_loaded": len(agents)})
    return rows


def prefill_agreement(ckpt: str, data: str, repeats: int) -> dict:
    """fp32 and bf16 prefill side by side on recorded demos (see the module docstring)."""
    from flowvla_bench.data.layout import IMAGE_OBS, demo_files, demo_names, open_dataset, read_demo
    from flowvla_bench.models.proprio import PROPRIO_KEYS

    agents = {p: FlowVLAPolicy(checkpoint=Path(ckpt), prefill=p) for p in ("fp32", "bf16")}
    chunk = agents["fp32"].execute
    same_chunks, same, positions, diffs, errors = 0, 0, 0, [], {p: [] for p in agents}
    observations = []
    for path in demo_files(Path(data)):
        with open_dataset(path) as f:
            instruction = str(f["data"].attrs["language_instruction"])
            demo = read_demo(f, demo_names(f)[0])
        actions, kf = demo["actions"], demo["obs"]["keyframe_index"]
        proprio = np.concatenate([demo["obs"][k] for k in PROPRIO_KEYS], 1)
        views = {k: demo["obs"][k] for k in IMAGE_OBS}
        for agent in agents.values():
            agent.reset(instruction, {})
        for t, start in enumerate(kf):
            if start + chunk > len(actions):
                break
            obs = {k: v[t] for k, v in views.items()} | {"proprio": proprio[start]}
            observations.append(obs)
            out = {p: agent.act(obs) for p, agent in agents.items()}
            a, b = agents["fp32"].last_tokens, agents["bf16"].last_tokens
            same_chunks += a == b
            same += sum(x == y for x, y in zip(a, b, strict=False))
            positions += max(len(a), len(b))
            diffs.append(np.abs(out["fp32"] - out["bf16"]).mean())
            for p in agents:
                errors[p].append(np.abs(out[p] - actions[start:start + chunk]).mean())
    timing = {}
    for p, agent in agents.items():  # the trained model's own chunk lengths, one core
        agent.reset(instruction, {})
        frames = iter(observations * (repeats + 2))
        timing[p] = timed(lambda a=agent, f=frames: a.act(next(f)), repeats * 5)[1]
    return {"checkpoint": ckpt, "data": data, "chunks": len(diffs),
            "same_chunks": same_chunks / len(diffs), "same_tokens": same / max(positions, 1),
            "action_diff": float(np.mean(diffs)),
            "expert_error": {p: float(np.mean(e)) for p, e in errors.items()},
            "ms_per_chunk": timing}


def main() -> None:
    from _common import machine, write

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--fast", default="ckpt/fast-libero_spatial")
    p.add_argument("--vq", default="ckpt/vq-mini")
    p.add_argument("--data", default="data/libero_spatial")
    p.add_argument("--tokens", type=int, help="tokens per chunk (default: data mean)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--configs", default="tiny,mini")
    p.add_argument("--threads", default="1")
    p.add_argument("--decoders", default=",".join(DECODERS))
    p.add_argument("--checkpoint", help="a trained stage-2 checkpoint: bf16 against fp32 "
                   "prefill on the --data demos")
    a = p.parse_args()
    bad = set(a.decoders.split(",")) - set(DECODERS)
    if bad:
        p.error(f"unknown decoders {sorted(bad)}; valid: {', '.join(DECODERS)}")
    if a.checkpoint and not (Path(a.checkpoint) / "config.json").exists():
        p.error(f"--checkpoint {a.checkpoint}: not a checkpoint directory (no config.json)")
    info = machine()
    tmp = Path(tempfile.mkdtemp())
    fast_dir, vq_dir = Path(a.fast), Path(a.vq)
    if not vq_dir.exists():
        torch.manual_seed(0)
        vq_dir = tmp / "vq"
        VQTokenizer(get_config("mini")).save(vq_dir)
    fast, vq = FASTTokenizer.load(fast_dir), VQTokenizer.load(vq_dir)
    n_tok = a.tokens or round(mean_fast_tokens(fast, Path(a.data)))
    prov = provenance()
    print(f"FlowVLA inference latency (git {prov['git_sha']}, VQ {vq_dir}, FAST {fast_dir}, "
          f"{n_tok} tokens per chunk, median of {a.repeats}, load "
          f"{info['load_avg_start'][0]:.1f})\n")
    print("| config | params | decoder | history | context tokens | threads | ms / chunk "
          "(wall) | ms / chunk (CPU) | best (CPU) | ms / token (CPU) | VQ encode (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    vocab = Vocabulary(fit_text_tokenizer([INSTRUCTION]), vq.codebook_size, fast.vocab_size)
    rows = []
    ctx = multiprocessing.get_context("spawn")
    for name in a.configs.split(","):
        cfg = FlowVLAConfig.named(name)
        model = build_model(cfg, vocab.size)
        ckpt = tmp / name
        save_checkpoint(ckpt, model, cfg, vocab, 2, 0, {
            "vq": str(vq_dir.resolve()), "fast": str(fast_dir.resolve()),
            "vq_hash": checkpoint_hash(vq_dir), "fast_hash": checkpoint_hash(fast_dir),
            "proprio_q01": [0.0] * 8, "proprio_q99": [1.0] * 8})
        for threads in (int(t) for t in a.threads.split(",")):
            with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                measured = pool.submit(measure, str(ckpt), a.decoders.split(","), threads,
                                       n_tok, a.repeats).result()
            for r in measured:
                r.update(config=name, params_m=n_params(model) / 1e6)
                rows.append(r)
                print(f"| {name} | {r['params_m']:.2f}M | {r['decoder']} | {r['history']} | "
                      f"{r['context_tokens']} | {threads} | {r['ms_per_chunk']:.1f} | "
                      f"{r['cpu_ms_per_chunk']:.1f} | {r['best_cpu_ms_per_chunk']:.1f} | "
                      f"{r['cpu_ms_per_token']:.2f} | "
                      f"{r['vq_encode_cpu_ms']:.1f} |")
    lean_mini = [r for r in rows if r["config"] == "mini" and r["decoder"] == "lean"
                 and r["threads"] == 1]
    record = {"machine": info, "tokens_per_chunk": n_tok, "repeats": a.repeats,
              "vq": str(vq_dir), "fast": str(fast_dir), "rows": rows}
    if lean_mini:
        record["target"] = {"what": "mini, 1 core, ms per chunk <= 15",
                            "ms": lean_mini[0]["ms_per_chunk"],
                            "cpu_ms": lean_mini[0]["cpu_ms_per_chunk"],
                            "best_cpu_ms": lean_mini[0]["best_cpu_ms_per_chunk"], "goal": 15.0}
    if a.checkpoint:
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            record["bf16_prefill"] = pool.submit(prefill_agreement, a.checkpoint, a.data,
                                                 a.repeats).result()
        g = record["bf16_prefill"]
        print(f"\nbf16 prefill on {a.checkpoint}: {g['chunks']} chunks, the same tokens in "
              f"{g['same_chunks']:.0%}, the same token at a position in "
              f"{g['same_tokens']:.0%}; executed actions differ by {g['action_diff']:.4f} "
              f"(error against the expert {g['expert_error']['fp32']:.4f}); ms per chunk "
              f"{g['ms_per_chunk']['fp32']:.1f} (fp32), {g['ms_per_chunk']['bf16']:.1f} (bf16)")
    print(f"\nwrote {write('inference_latency', record)}")


if __name__ == "__main__":
    main()
