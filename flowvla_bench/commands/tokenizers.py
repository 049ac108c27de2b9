"""CLI: ``flowvla-bench train-vq``, ``eval-vq`` and ``fit-fast``."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from flowvla_bench.commands.options import given


def _provenance_line() -> str:
    from flowvla_bench.provenance import provenance

    prov = provenance()
    return (f"`flowvla-bench {' '.join(sys.argv[1:])}` (flowvla-bench {prov['version']}, "
            f"git {prov['git_sha']})")


def _threads(n: int | None) -> None:
    import torch

    if n:
        torch.set_num_threads(n)


@dataclass
class VQOverrides:
    """VQConfig fields that ``train-vq`` overrides (None: the named config's)."""

    codebook_size: int | None = None
    downsample: int | None = None
    image_size: int | None = None


def cmd_train_vq(args) -> None:
    from flowvla_bench.data.layout import demo_files
    from flowvla_bench.models.vq import get_config
    from flowvla_bench.models.vq_train import load_images, train_vq

    _threads(args.threads)
    config = replace(get_config(args.config), **given(args.overrides))
    cfg = args.train
    files = demo_files(args.data)
    train = load_images(files, config.image_size, "train", cfg.holdout_every)
    held = load_images(files, config.image_size, "eval", cfg.holdout_every)
    print(f"train-vq {config.name}: {len(train.frames)} frames + {len(train.flow_maps)} flow "
          f"maps for training, {len(held.frames)} + {len(held.flow_maps)} held out")
    result = train_vq(config, train, held, args.out, cfg, fresh=args.fresh,
                      stop_at=args.stop_after)
    last = result["history"][-1] if result["history"] else {}
    print(f"\n{_provenance_line()}\nsteps {result['step']}, train wall time "
          f"{result['wall_time_s']:.0f} s; last eval: {json.dumps(last)}\ncheckpoint: {args.out}")


def cmd_eval_vq(args) -> None:
    from flowvla_bench.data.layout import demo_files
    from flowvla_bench.models.vq import VQTokenizer
    from flowvla_bench.models.vq_train import evaluate_vq, load_images, side_by_side

    _threads(args.threads)
    model = VQTokenizer.load(args.ckpt)
    files = demo_files(args.data)
    data = load_images(files, model.config.image_size, args.split, args.holdout_every,
                       with_flow=True)
    report = evaluate_vq(model, data)
    meta = json.loads((Path(args.ckpt) / "config.json").read_text())
    report["checkpoint"] = {"path": args.ckpt, "step": meta.get("step"),
                            "train_wall_time_s": meta.get("wall_time_s"),
                            "config": meta["config"]}
    if args.png:
        report["png"] = str(side_by_side(model, data, args.png))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    c = model.config
    print(f"\nVQ {c.name} ({c.image_size}² input, {c.downsample}x down, {c.tokens_per_image} "
          f"tokens, codebook {c.codebook_size}), step {meta.get('step')}, {args.split} split: "
          f"{_provenance_line()}\n")
    print("| images | count | PSNR dB | perplexity | used codes |")
    print("|---|---|---|---|---|")
    for kind in ("frames", "flow_maps", "all"):
        r = report[kind]
        psnr = f"{r['psnr_db']:.2f}" if "psnr_db" in r else "-"
        print(f"| {kind} | {r.get('count', '-')} | {psnr} | {r['perplexity']:.1f} | "
              f"{r['used_codes']} / {c.codebook_size} |")
    e = report["flow_epe"]
    print(f"\nFlow EPE at {e['native_size']}² (flow -> RGB -> {c.image_size}² -> tokens -> "
          f"RGB -> flow), {e['moving_fraction']:.1%} of pixels moving (> 0.5 px):\n")
    print("| path | EPE valid px | EPE moving px |")
    print("|---|---|---|")
    for name in ("vq", "no_vq_floor", "zero_flow"):
        print(f"| {name} | {e[name]['epe_valid_px']:.3f} | {e[name]['epe_moving_px']:.3f} |")
    if args.png:
        print(f"\nside-by-side: {report['png']}")


def cmd_fit_fast(args) -> None:
    import numpy as np

    from flowvla_bench.data.layout import demo_files, demo_names, open_dataset, read
    from flowvla_bench.models.fast import FASTTokenizer, action_chunks

    train, held = [], []
    for path in demo_files(args.data):
        with open_dataset(path) as f:
            for i, name in enumerate(demo_names(f)):
                chunks = action_chunks(read(f, f"data/{name}/actions"), args.chunk, args.stride)
                is_held = i % args.holdout_every == args.holdout_every - 1
                (held if is_held else train).append(chunks)
    if not train or not held:
        raise ValueError(f"need train and held-out demos (holdout_every={args.holdout_every}); "
                         f"got {len(train)} and {len(held)}")
    train_c, held_c = np.concatenate(train), np.concatenate(held)
    tok = FASTTokenizer.fit(train_c, vocab_size=args.vocab_size, scale=args.scale,
                            normalise=args.normalise)
    tok.save(args.out)
    tok = FASTTokenizer.load(args.out)  # report on what was saved
    ids = tok.encode(held_c)
    rec, fallbacks = tok.decode(ids)
    n_tok = np.array([len(t) for t in ids])
    naive = args.chunk * tok.dims  # one token per dimension per step (per-dim binning)
    err = np.abs(rec - held_c)
    # the part of the error that is clipping to [low, high], not DCT rounding
    clipped = tok.denormalize(tok.normalize(held_c))
    clip_err = np.abs(clipped - held_c)
    report = {"train_chunks": len(train_c), "held_out_chunks": len(held_c),
              "vocab_size": tok.vocab_size, "chunk": args.chunk, "dims": tok.dims,
              "scale": args.scale, "mean_tokens_per_chunk": float(n_tok.mean()),
              "max_tokens_per_chunk": int(n_tok.max()), "naive_tokens_per_chunk": naive,
              "compression_vs_binning": float(naive / n_tok.mean()), "fallbacks": fallbacks,
              "max_abs_err": err.max((0, 1)).tolist(), "mean_abs_err": err.mean((0, 1)).tolist(),
              "max_abs_err_clipping_only": clip_err.max((0, 1)).tolist(),
              "normalise": tok.stats.normalise, "low": tok.stats.low, "high": tok.stats.high}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    print(f"\nFAST on {len(train_c)} train / {len(held_c)} held-out chunks of {args.chunk} x "
          f"{tok.dims} (stride {args.stride}), vocab {tok.vocab_size}, scale {args.scale}, "
          f"normalise {tok.stats.normalise}: "
          f"{_provenance_line()}\n")
    print(f"mean tokens per chunk {n_tok.mean():.2f} (max {n_tok.max()}); naive per-dimension "
          f"binning {naive}: compression {naive / n_tok.mean():.2f}x; fallbacks {fallbacks}\n")
    print("| dim | low | high | max abs err | mean abs err | max abs err from clipping |")
    print("|---|---|---|---|---|---|")
    for d in range(tok.dims):
        print(f"| {d} | {tok.stats.low[d]:.3f} | {tok.stats.high[d]:.3f} | "
              f"{report['max_abs_err'][d]:.4f} | {report['mean_abs_err'][d]:.4f} | "
              f"{report['max_abs_err_clipping_only'][d]:.4f} |")
    print(f"\nsaved: {args.out}")


def add_commands(sub) -> None:
    p = sub.add_parser("train-vq", help="train the VQ tokenizer shared by frames and flow maps")
    p.add_config("flowvla_bench.models.vq_train:TrainConfig", "train")
    p.add_config(VQOverrides, "overrides")
    p.add_argument("--data", nargs="+", required=True, help="dataset files or folders")
    p.add_argument("--config", default="mini", help="tiny, mini or base")
    p.add_argument("--out", required=True, help="checkpoint directory (resumed if present)")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    p.add_argument("--stop-after", type=int,
                   help="end this run at that step (schedule unchanged); rerun to resume")
    p.set_defaults(func=cmd_train_vq)

    p = sub.add_parser("eval-vq", help="PSNR, codebook usage and flow EPE of a VQ tokenizer")
    p.add_argument("--ckpt", required=True)
    p.add_argument("--data", nargs="+", required=True)
    p.add_argument("--split", default="eval", choices=("eval", "train"))
    p.add_argument("--holdout-every", type=int, default=5)
    p.add_argument("--png", help="write a side-by-side PNG here")
    p.add_argument("--json", help="also write the report here")
    p.add_argument("--threads", type=int)
    p.set_defaults(func=cmd_eval_vq)

    p = sub.add_parser("fit-fast", help="fit the FAST action tokenizer and report its quality")
    p.add_argument("--data", nargs="+", required=True)
    p.add_argument("--chunk", type=int, default=10)
    p.add_argument("--stride", type=int, default=1, help="steps between chunk starts")
    p.add_argument("--vocab-size", type=int, default=1024)
    p.add_argument("--scale", type=float, default=10.0)
    p.add_argument("--normalise", choices=("minmax", "quantile"), default="minmax",
                   help="action bounds: the range, or the 1st/99th quantiles (FAST's rule)")
    p.add_argument("--holdout-every", type=int, default=5)
    p.add_argument("--out", required=True)
    p.add_argument("--json")
    p.set_defaults(func=cmd_fit_fast)
