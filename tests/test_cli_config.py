"""The subcommands' flags are generated from their config dataclasses
(``flowvla_bench/commands/options.py``). Command lines recorded in docs/ build the same
configs as the hand-written flags did; each config field is one flag; bad values and
``--help`` still say what is valid and what the defaults are."""

from __future__ import annotations

import argparse
import dataclasses
import io
import os
import shlex
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from flowvla_bench.cli import build_parser, main

CONVERTED = ("train", "train-baseline", "train-vq", "collect", "run")
CPUS = os.cpu_count() or 1
THIS_LINE = "<the command line itself>"  # what a run records when not given --command


class Captured(Exception):
    """Raised in place of the call that does a command's work, with that call's arguments."""


def _stop(*args, **kwargs):
    raise Captured(args, kwargs)


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _make_inputs(argv: list[str]) -> None:
    """Empty folders for what the command checks exists: tokenizers, checkpoints and the
    stage-1 run that stage 2 starts from."""
    value = {flag: argv[i + 1] for i, flag in enumerate(argv[:-1]) if flag.startswith("--")}
    suite, mode = value.get("--suite", ""), value.get("--mode", "full")
    for path in ("ckpt/vq-mini", f"ckpt/fast-{suite}", f"runs/flowvla/{suite}/{mode}/stage1/last",
                 *(value[f] for f in ("--vq", "--fast", "--init", "--checkpoint") if f in value)):
        Path(path).mkdir(parents=True, exist_ok=True)


def capture(line: str, monkeypatch: pytest.MonkeyPatch, cwd: Path) -> dict:
    """Runs the command line ``line`` in ``cwd`` up to the call that would do its work, and
    returns the fields of the configs it gave that call."""
    import torch

    argv = shlex.split(line)[1:]
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["flowvla-bench", *argv])
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)
    for work in ("flowvla_bench.models.flowvla.train.train",
                 "flowvla_bench.models.baselines.train.train",
                 "flowvla_bench.models.vq_train.train_vq",
                 "flowvla_bench.data.collect.collect",
                 "flowvla_bench.harness.runner.run"):
        monkeypatch.setattr(work, _stop)
    read = {}
    monkeypatch.setattr("flowvla_bench.data.layout.demo_files",
                        lambda paths: read.setdefault("data", paths) and [])
    monkeypatch.setattr("flowvla_bench.models.vq_train.load_images",
                        lambda *a, **k: SimpleNamespace(frames=[], flow_maps=[]))
    _make_inputs(argv)
    with pytest.raises(Captured) as info:
        main(argv)
    args, kwargs = info.value.args
    if argv[0] == "train-vq":
        config, _, _, out, cfg = args
        return {"data": read["data"], "vq": _fields(config), "train": _fields(cfg), "out": out,
                **kwargs}
    found = _fields(args[0])
    if argv[0] in ("run", "expert"):
        spec = found.pop("spec")
        found["spec"] = {"name": spec.name, "settings": spec.settings,
                         "train_seed": spec.train_seed,
                         "checkpoint": spec.checkpoint and str(spec.checkpoint.relative_to(cwd))}
        if found["command"] == "flowvla-bench " + shlex.join(argv):
            found["command"] = THIS_LINE
    return found


# What the hand-written flags of e0ec6c5 built from a command line with only the required
# flags, every field written out; a case below lists the fields where its line differs.
BEFORE = {
    "train": {"stage": 1, "data": [Path("data/libero_spatial")], "vq": Path("ckpt/vq-mini"),
              "fast": Path("ckpt/fast-libero_spatial"),
              "out": Path("runs/flowvla/libero_spatial/full/stage1"), "config": "mini",
              "mode": "full", "seed": 0, "data_fraction": 1.0, "init": None, "steps": None,
              "batch_size": None, "save_every": 200, "eval_every": 0, "holdout_every": 0,
              "val_every": 100, "wrist": False, "proprio": False, "threads": None,
              "precision": "fp32", "overrides": {}},
    "train-baseline": {"agent": "bc", "data": [Path("data/libero_spatial")],
                       "out": Path("runs/baselines/bc/libero_spatial/mini/seed0"),
                       "config": "mini", "seed": 0, "data_fraction": 1.0, "steps": None,
                       "batch_size": None, "save_every": 200, "holdout_every": 0,
                       "val_every": 100, "keep_every": 0, "threads": None, "overrides": {}},
    "train-vq": {"data": ["data/libero_spatial"],
                 "vq": {"name": "mini", "image_size": 64, "downsample": 8, "codebook_size": 512,
                        "channels": (16, 32, 64, 64), "layers_per_block": 1, "latent_dim": 32,
                        "codebook_dim": 8, "norm_groups": 8, "mid_attention": True,
                        "commitment_weight": 0.25, "ema_decay": 0.9, "dead_code_ratio": 0.1,
                        "kmeans_init": True},
                 "train": {"steps": 600, "batch_size": 16, "lr": 0.001, "warmup": 30,
                           "weight_decay": 0.0, "flow_fraction": 0.5, "eval_every": 100,
                           "seed": 0, "holdout_every": 5},
                 "out": "ckpt/vq-mini", "fresh": False, "stop_at": None},
    "collect": {"suite": "libero_spatial", "demos_per_task": 50, "first_state": 0, "out": "data",
                "workers": CPUS, "keyframe_every": 10, "all_frames": False, "camera_size": 128,
                "robot_mesh": "hull", "tessellation": "coarse", "tasks": None,
                "live_render": False, "action_noise": 0.0, "expert_version": 2},
    "run": {"suite": "libero_spatial", "tasks": [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], "trials": 50,
            "variants": [None], "protocol": None, "trial_stride": 1, "workers": 1,
            "video_every": 0, "out": Path("results"), "seed": 0, "max_steps": None,
            "command": THIS_LINE, "backend": "process", "ray_address": None,
            "extra": {},
            "spec": {"name": "random", "settings": {"chunk": 1}, "train_seed": None,
                     "checkpoint": None}},
    "expert": {"suite": "libero_spatial", "tasks": [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], "trials": 50,
               "variants": [None], "protocol": None, "trial_stride": 1, "workers": CPUS,
               "video_every": 0, "out": Path("results"), "seed": 0, "max_steps": None,
               "command": THIS_LINE, "backend": "process", "ray_address": None,
               "extra": {},
               "spec": {"name": "scripted", "settings": {}, "train_seed": None,
                        "checkpoint": None}},
}

CASES = [
    # only the required flags (not in the docs): what BEFORE holds
    ("flowvla-bench train --stage 1 --suite libero_spatial", {}),
    ("flowvla-bench train-baseline --agent bc --suite libero_spatial", {}),
    ("flowvla-bench train-vq --data data/libero_spatial --out ckpt/vq-mini", {}),
    ("flowvla-bench collect --suite libero_spatial", {}),
    ("flowvla-bench run --agent random --suite libero_spatial", {}),
    ("flowvla-bench expert --suite libero_spatial", {}),
    # from docs/*.md
    ("flowvla-bench train --stage 1 --mode full --suite libero_spatial --config mini --seed 0", {}),
    ("flowvla-bench train --stage 2 --mode full --suite libero_spatial --config mini --seed 0",
     {"stage": 2, "out": Path("runs/flowvla/libero_spatial/full/stage2"),
      "init": Path("runs/flowvla/libero_spatial/full/stage1/last")}),
    ("flowvla-bench train --stage 1 --mode no_cot --suite libero_spatial --config tiny --seed "
     "0 --vq runs/flowvla/vq-tiny --steps 300 --threads 1 --out "
     "runs/flowvla/libero_spatial/no_cot/stage1",
     {"vq": Path("runs/flowvla/vq-tiny"),
      "out": Path("runs/flowvla/libero_spatial/no_cot/stage1"), "config": "tiny",
      "mode": "no_cot", "steps": 300, "threads": 1}),
    ("flowvla-bench train --stage 1 --mode full   --suite libero_spatial --config mini --vq "
     "runs/flowvla/vq-tiny --threads 1 --seed 0 --steps 400 --holdout-every 5 --val-every 50 "
     "--save-every 100 --out runs/flowvla/mini_val/full/stage1",
     {"vq": Path("runs/flowvla/vq-tiny"), "out": Path("runs/flowvla/mini_val/full/stage1"),
      "steps": 400, "save_every": 100, "holdout_every": 5, "val_every": 50, "threads": 1}),
    ("flowvla-bench train --stage 2 --mode full --suite libero_spatial --config mini --seed 0 "
     "--vq runs/flowvla/vq-tiny --steps 600 --save-every 100 --threads 1 --init "
     "runs/flowvla/mini/libero_spatial/full/stage1/last --out "
     "runs/flowvla/mini/libero_spatial/full/stage2",
     {"stage": 2, "vq": Path("runs/flowvla/vq-tiny"),
      "out": Path("runs/flowvla/mini/libero_spatial/full/stage2"),
      "init": Path("runs/flowvla/mini/libero_spatial/full/stage1/last"), "steps": 600,
      "save_every": 100, "threads": 1}),
    ("flowvla-bench train --stage 2 --mode full --suite libero_spatial --config mini --seed 0 "
     "--data data/fy_flow/libero_spatial data/fy_clean/libero_spatial --vq "
     "ckpt/vq-mini-fy-spatial --fast ckpt/fast-fy-spatial --init runs/fv-S-fy/full/stage1/last "
     "--out runs/fv-S-fymix10k/full/stage2 --steps 10000 --phases 10 --threads 1 "
     "--holdout-every 25 --eval-every 5000 --eval-trials 2",
     {"stage": 2,
      "data": [Path("data/fy_flow/libero_spatial"), Path("data/fy_clean/libero_spatial")],
      "vq": Path("ckpt/vq-mini-fy-spatial"), "fast": Path("ckpt/fast-fy-spatial"),
      "out": Path("runs/fv-S-fymix10k/full/stage2"),
      "init": Path("runs/fv-S-fy/full/stage1/last"), "steps": 10000, "eval_every": 5000,
      "holdout_every": 25, "threads": 1, "overrides": {"phases": 10}}),
    # not in the docs: the FlowVLAConfig overrides, the bool flags and bf16
    ("flowvla-bench train --stage 2 --mode grouped --suite libero_goal --from-scratch --wrist "
     "--proprio --proprio-rep axis_angle --lr 1e-4 --frame-loss-weight 0.5 --keyframes 3 "
     "--history 2 --batch-size 8 --data-fraction 0.5 --precision bf16 --eval-workers 2",
     {"stage": 2, "data": [Path("data/libero_goal")], "fast": Path("ckpt/fast-libero_goal"),
      "out": Path("runs/flowvla/libero_goal/grouped/stage2"), "mode": "grouped",
      "data_fraction": 0.5, "batch_size": 8, "wrist": True, "proprio": True, "precision": "bf16",
      "overrides": {"frame_loss_weight": 0.5, "keyframes_per_sample": 3, "history": 2,
                    "lr": 0.0001, "proprio_rep": "axis_angle"}}),
    ("flowvla-bench train-baseline --agent bc --suite libero_spatial --set epochs=20 --set "
     "width=32",
     {"overrides": {"epochs": 20.0, "width": 32}}),
    ("flowvla-bench train-baseline --agent diffusion --suite libero_spatial --config mini "
     "--seed 0 --steps 1500 --threads 1",
     {"agent": "diffusion", "out": Path("runs/baselines/diffusion/libero_spatial/mini/seed0"),
      "steps": 1500, "threads": 1}),
    ("flowvla-bench train-baseline --agent bc --suite libero_spatial --data "
     "data/v2/libero_spatial --seed 0 --batch-size 64 --set width=16 --set epochs=6 --wrist "
     "--holdout-every 25 --val-every 500 --save-every 500 --keep-every 1500 --threads 1 --out "
     "runs/bc-w16-wrist",
     {"data": [Path("data/v2/libero_spatial")], "out": Path("runs/bc-w16-wrist"),
      "batch_size": 64, "save_every": 500, "holdout_every": 25, "val_every": 500,
      "keep_every": 1500, "threads": 1, "overrides": {"wrist": True, "width": 16, "epochs": 6.0}}),
    ("flowvla-bench train-baseline --agent bc --suite libero_spatial --data "
     "data/v2/libero_spatial --seed 0 --batch-size 64 --set width=16 --set epochs=12 "
     "--language learned --holdout-every 25 --val-every 500 --save-every 500 --threads 1 --out "
     "runs/bc-w16-learned",
     {"data": [Path("data/v2/libero_spatial")], "out": Path("runs/bc-w16-learned"),
      "batch_size": 64, "save_every": 500, "holdout_every": 25, "val_every": 500, "threads": 1,
      "overrides": {"language": "learned", "width": 16, "epochs": 12.0}}),
    ("flowvla-bench train-baseline --agent diffusion --suite libero_spatial --data "
     "data/v2/libero_spatial data/v2dart/libero_spatial --out runs/dp-S-50dart --config mini "
     "--seed 0 --batch-size 64 --set width=16 --set epochs=6 --holdout-every 25 --threads 1",
     {"agent": "diffusion",
      "data": [Path("data/v2/libero_spatial"), Path("data/v2dart/libero_spatial")],
      "out": Path("runs/dp-S-50dart"), "batch_size": 64, "holdout_every": 25, "threads": 1,
      "overrides": {"width": 16, "epochs": 6.0}}),
    # not in the docs: the BaselineConfig overrides and --no-proprio
    ("flowvla-bench train-baseline --agent diffusion --suite libero_object --config tiny "
     "--conditioning concat --inference-steps 5 --no-proprio --lr 3e-4 --data-fraction 0.5",
     {"agent": "diffusion", "data": [Path("data/libero_object")],
      "out": Path("runs/baselines/diffusion/libero_object/tiny/seed0"), "config": "tiny",
      "data_fraction": 0.5,
      "overrides": {"lr": 0.0003, "conditioning": "concat", "inference_steps": 5,
                    "proprio": False}}),
    ("flowvla-bench train-vq --data data/libero_spatial --config mini --out ckpt/vq-mini", {}),
    ("flowvla-bench train-vq --data data/libero_spatial --config tiny --out "
     "runs/flowvla/vq-tiny --steps 300 --threads 1 --fresh",
     {"vq": {"name": "tiny", "image_size": 32, "downsample": 4, "codebook_size": 128,
             "channels": (16, 32, 32), "layers_per_block": 1, "latent_dim": 32,
             "codebook_dim": 8, "norm_groups": 8, "mid_attention": False,
             "commitment_weight": 0.25, "ema_decay": 0.9, "dead_code_ratio": 0.1,
             "kmeans_init": True},
      "train": {"steps": 300, "batch_size": 16, "lr": 0.001, "warmup": 30, "weight_decay": 0.0,
                "flow_fraction": 0.5, "eval_every": 100, "seed": 0, "holdout_every": 5},
      "out": "runs/flowvla/vq-tiny", "fresh": True}),
    ("flowvla-bench train-vq --data data/train/libero_spatial data/train/libero_object "
     "data/train/libero_goal data/train/libero_long --config mini --out ckpt/vq-mini-joint "
     "--steps 1000 --holdout-every 5 --threads 1 --fresh",
     {"data": ["data/train/libero_spatial", "data/train/libero_object", "data/train/libero_goal",
               "data/train/libero_long"],
      "train": {"steps": 1000, "batch_size": 16, "lr": 0.001, "warmup": 30, "weight_decay": 0.0,
                "flow_fraction": 0.5, "eval_every": 100, "seed": 0, "holdout_every": 5},
      "out": "ckpt/vq-mini-joint", "fresh": True}),
    ("flowvla-bench train-vq --data data/train/libero_long data/libero_spatial --config mini "
     "--out ckpt/vq-mini-s3 --steps 1000 --eval-every 250 --threads 1",
     {"data": ["data/train/libero_long", "data/libero_spatial"],
      "train": {"steps": 1000, "batch_size": 16, "lr": 0.001, "warmup": 30, "weight_decay": 0.0,
                "flow_fraction": 0.5, "eval_every": 250, "seed": 0, "holdout_every": 5},
      "out": "ckpt/vq-mini-s3"}),
    # not in the docs: the VQConfig overrides and the rest of the schedule
    ("flowvla-bench train-vq --data d1 d2 --config base --out o --codebook-size 256 "
     "--image-size 64 --batch-size 8 --lr 5e-4 --flow-fraction 0.25 --seed 3 --stop-after 50",
     {"data": ["d1", "d2"],
      "vq": {"name": "base", "image_size": 64, "downsample": 8, "codebook_size": 256,
             "channels": (128, 128, 256, 512), "layers_per_block": 2, "latent_dim": 256,
             "codebook_dim": 32, "norm_groups": 32, "mid_attention": True,
             "commitment_weight": 0.25, "ema_decay": 0.9, "dead_code_ratio": 0.1,
             "kmeans_init": True},
      "train": {"steps": 600, "batch_size": 8, "lr": 0.0005, "warmup": 30, "weight_decay": 0.0,
                "flow_fraction": 0.25, "eval_every": 100, "seed": 3, "holdout_every": 5},
      "out": "o", "stop_at": 50}),
    ("flowvla-bench collect --suite libero_spatial --demos-per-task 50 --out data/",
     {"out": "data/", "workers": 2}),
    ("flowvla-bench collect --suite libero_long --tasks 9 --demos-per-task 50 --first-state "
     "100 --all-frames --workers 1 --action-noise 0.1 --out data/fy3_t09",
     {"suite": "libero_long", "first_state": 100, "out": "data/fy3_t09", "workers": 1,
      "all_frames": True, "tasks": (9,), "action_noise": 0.1}),
    ("flowvla-bench collect --suite libero_goal --tasks 3 --demos-per-task 150 --first-state "
     "150 --all-frames --workers 1 --action-noise 0.1 --expert-version 2 --out data/fy4_t03",
     {"suite": "libero_goal", "demos_per_task": 150, "first_state": 150, "out": "data/fy4_t03",
      "workers": 1, "all_frames": True, "tasks": (3,), "action_noise": 0.1}),
    ("flowvla-bench collect --suite libero_object --demos-per-task 50 --first-state 100 "
     "--all-frames --workers 2 --action-noise 0.1 --expert-version 3 --out data/v3dart",
     {"suite": "libero_object", "first_state": 100, "out": "data/v3dart", "workers": 2,
      "all_frames": True, "action_noise": 0.1, "expert_version": 3}),
    # not in the docs: two tasks, --keyframe-every and --camera-size
    ("flowvla-bench collect --suite libero_goal --tasks 0,2 --keyframe-every 5 --camera-size "
     "64 --workers 1",
     {"suite": "libero_goal", "workers": 1, "keyframe_every": 5, "camera_size": 64,
      "tasks": (0, 2)}),
    ("flowvla-bench run --agent remote --set host=gpu-box --set port=8000 --suite "
     "libero_spatial",
     {"spec": {"name": "remote",
               "settings": {"host": "gpu-box", "port": 8000, "observation": "auto",
                            "image_size": "auto", "orientation": "auto", "execute": 0,
                            "connect_timeout": 5.0, "timeout": 60.0,
                            "image_key": "observation/image",
                            "wrist_image_key": "observation/wrist_image",
                            "state_key": "observation/state", "prompt_key": "prompt",
                            "episode_key": "flowvla/episode"},
               "train_seed": None, "checkpoint": None}}),
    ("flowvla-bench run --agent scripted --suite libero_goal --protocol robustness",
     {"suite": "libero_goal",
      "variants": [None, "robot_init=small", "robot_init=large", "layout=small", "layout=large",
                   "object_yaw=small", "object_yaw=large", "language=paraphrase1",
                   "language=paraphrase2", "language=paraphrase3", "language=synonym",
                   "sensor_noise=low", "sensor_noise=high"],
      "protocol": "robustness",
      "spec": {"name": "scripted", "settings": {}, "train_seed": None, "checkpoint": None}}),
    ("flowvla-bench run --agent random --suite simpler_stack_block --trials 8 --trial-stride 3",
     {"suite": "simpler_stack_block", "tasks": [0], "trials": 8, "trial_stride": 3}),
    ("flowvla-bench run --agent scripted --suite libero_spatial --trials 50 --workers 2 --out "
     "results/",
     {"workers": 2,
      "spec": {"name": "scripted", "settings": {}, "train_seed": None, "checkpoint": None}}),
    ("flowvla-bench run --agent bc-dart --checkpoint runs/bc-L-fy2/last --train-seed 0 --suite "
     "libero_long --tasks 2,9 --trials 10 --workers 1 --set execute=5 --out "
     "runs/eval/probe-L-exec5/",
     {"suite": "libero_long", "tasks": [2, 9], "trials": 10,
      "out": Path("runs/eval/probe-L-exec5"),
      "spec": {"name": "bc-dart", "settings": {"kind": "bc", "threads": 1, "execute": 5},
               "train_seed": 0, "checkpoint": "runs/bc-L-fy2/last"}}),
    # the docs' line without --trials fails (50 > 24 states) before and after
    ("flowvla-bench run --agent random --suite simpler_carrot_on_plate --protocol "
     "variant_aggregation --trials 8 --trial-stride 3",
     {"suite": "simpler_carrot_on_plate", "tasks": [0], "trials": 8,
      "variants": ["lighting=darker", "lighting=brighter", "lighting=warm", "lighting=side",
                   "table=wood", "table=dark", "table=green", "table=metal", "background=dark",
                   "background=brown", "background=blue", "distractors=few", "distractors=more",
                   "camera=alt1", "camera=alt2", "robot_color=red", "robot_color=blue",
                   "robot_color=black"],
      "protocol": "variant_aggregation", "trial_stride": 3}),
    # not in the docs: --variant repeated, and the rest of RunConfig's flags
    ("flowvla-bench run --agent random --suite libero_object --variant lighting=darker "
     "--variant camera=left --seed 3 --max-steps 20 --video-every 5 --backend ray "
     "--ray-address auto --command 'sweep cell'",
     {"suite": "libero_object", "variants": ["lighting=darker", "camera=left"], "video_every": 5,
      "seed": 3, "max_steps": 20, "command": "sweep cell", "backend": "ray",
      "ray_address": "auto"}),
    ("flowvla-bench expert --suite libero_goal --trials 50 --workers 2 --out "
     "results/expert_libero_goal.jsonl",
     {"suite": "libero_goal", "workers": 2, "out": Path("results/expert_libero_goal.jsonl")}),
    ("flowvla-bench expert --suite libero_long --tasks 9 --workers 1",
     {"suite": "libero_long", "tasks": [9], "workers": 1}),
]



@pytest.mark.parametrize("line, differs", CASES, ids=[f"{i:02d}-{line.split()[1]}"
                                                      for i, (line, _) in enumerate(CASES)])
def test_recorded_command_lines_build_what_they_built_before(line, differs, monkeypatch,
                                                             tmp_path):
    got, want = capture(line, monkeypatch, tmp_path), {**BEFORE[line.split()[1]], **differs}
    wrong = {k: {"now": got.get(k), "before": want.get(k)} for k in {*got, *want}
             if got.get(k) != want.get(k) or (k in got) != (k in want)}
    assert not wrong, f"`{line}` builds different values: {wrong}"


def subcommand(name: str) -> argparse.ArgumentParser:
    """The parser of ``flowvla-bench NAME``, with its generated flags added."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[name]
    parser.print_help(io.StringIO())  # adds the configs' flags, as parsing would
    return parser


@pytest.mark.parametrize("name", CONVERTED)
def test_each_config_field_is_one_flag_that_no_plain_flag_repeats(name):
    parser = subcommand(name)
    plain = [a.dest for a in parser._actions if "." not in a.dest and a.dest != "help"]
    generated: dict[str, list[str]] = {}
    for wrapper in parser._wrappers:  # simple-parsing's record of each dataclass added
        for f in dataclasses.fields(wrapper.dataclass):
            flags = [a for a in parser._actions if a.dest == f"{wrapper.dest}.{f.name}"]
            if f.metadata.get("cmd") is False:  # the command fills it in, from plain flags
                assert not flags and plain.count(f.name) <= 1, f"{name}: {f.name}"
                continue
            assert len(flags) == 1, f"{name}: {f.name} has {len(flags)} flags"
            flag = "--" + f.name.replace("_", "-")
            assert flag in flags[0].option_strings, f"{name}: {f.name} is not {flag}"
            generated.setdefault(f.name, []).append(wrapper.dataclass.__name__)
    assert generated, f"{name}: no flag is generated from a config"
    twice = {field: where for field, where in generated.items() if len(where) > 1}
    assert not twice, f"{name}: fields of two configs with one name: {twice}"
    repeated = sorted(set(plain) & set(generated))
    assert not repeated, f"{name}: plain flags that repeat a config field: {repeated}"


# The hand-written flags of e0ec6c5 ("!": required), and `expert`, which shares `run`'s code.
FLAGS_BEFORE = {
    "train": ("--stage! --mode --suite! --config --seed --data-fraction --out --data "
              "--vq --fast --init --from-scratch --steps --batch-size --lr "
              "--frame-loss-weight --keyframes --history --phases --wrist --proprio "
              "--proprio-rep --save-every --eval-every --holdout-every --val-every "
              "--eval-trials --eval-workers --threads --precision").split(),
    "train-baseline": ("--agent! --suite! --config --seed --data-fraction --out --data "
                       "--steps --batch-size --lr --language --conditioning "
                       "--inference-steps --wrist --no-proprio --set --save-every "
                       "--holdout-every --val-every --keep-every --threads").split(),
    "train-vq": ("--data! --config --out! --steps --batch-size --lr --eval-every "
                 "--flow-fraction --holdout-every --seed --codebook-size --downsample "
                 "--image-size --threads --fresh --stop-after").split(),
    "collect": ("--suite! --demos-per-task --first-state --out --workers "
                "--keyframe-every --all-frames --camera-size --tasks --action-noise "
                "--expert-version").split(),
    "run": ("--agent! --suite! --tasks --trials --trial-stride --variant --protocol "
            "--workers --backend --ray-address --video-every --out --seed --max-steps "
            "--checkpoint --train-seed --set --command").split(),
    "expert": ("--suite! --tasks --trials --workers --out").split(),
}


@pytest.mark.parametrize("name", [*CONVERTED, "expert"])
def test_every_flag_of_before_is_still_there_and_required_as_before(name):
    required = {s: a.required for a in subcommand(name)._actions for s in a.option_strings}
    for flag in FLAGS_BEFORE[name]:
        assert flag.rstrip("!") in required, f"{name} {flag.rstrip('!')} is gone"
        assert required[flag.rstrip("!")] == flag.endswith("!"), f"{name} {flag}"


@pytest.mark.parametrize("argv, message", [
    ("train --stage 1 --suite libero_spatial --config huge",
     "argument --config: invalid choice: 'huge' (choose from 'tiny', 'mini', 'base')"),
    ("train --stage 1 --suite libero_spatial --mode nope", "argument --mode: invalid choice: "
     "'nope' (choose from 'full', 'no_cot', 'no_flow_loss', 'grouped')"),
    ("train --stage 3 --suite libero_spatial",
     "argument --stage: invalid choice: '3' (choose from '1', '2')"),
    ("train --suite libero_spatial", "the following arguments are required: --stage"),
    ("train-baseline --agent gpt --suite libero_spatial",
     "argument --agent: invalid choice: 'gpt' (choose from 'bc', 'diffusion')"),
    ("train-vq --data d --out o --steps many", "argument --steps: invalid int value: 'many'"),
    ("collect --suite libero_spatial --demos-per-task 0",
     "error: --demos-per-task must be >= 1, got 0"),
    ("run --agent random --suite libero_spatial --protocol nope", "argument --protocol: invalid "
     "choice: 'nope' (choose from 'visual_matching', 'variant_aggregation', 'robustness')"),
])
def test_a_bad_value_names_the_option_and_what_is_valid(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv.split())
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("name", CONVERTED)
def test_help_lists_every_option_with_its_default(name, capsys):
    with pytest.raises(SystemExit):
        main([name, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for action in subcommand(name)._actions:
        for flag in action.option_strings:
            assert flag in text, f"{name} --help leaves out {flag}"
        if action.default not in (None, "", argparse.SUPPRESS):
            assert f"(default: {action.default})" in text, f"{name} --help: {action.dest}"
