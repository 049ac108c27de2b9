"""What the sweep scripts (``scripts/*_sweep.py``) share: a budget, cells that resume, and
evaluation records with provenance (the convergence analysis is ``experiments/convergence.py``).

A sweep is a grid of cells (mode x training seed x data fraction). A cell trains stage 1,
then stage 2, with ``flowvla_bench.models.flowvla.train.train`` (which resumes from its own
``last`` checkpoint), then runs the harness on the result (which skips the episodes it has
already recorded). A stage whose ``last`` checkpoint is at the budget's step count is
finished and is not started again.

The sweep keeps no ledger of its own. The checkpoints (written to ``*.tmp``, then renamed)
and the episode records (one fsynced JSONL line each) are its state, so a SIGKILL at any
point loses only the training steps since the last save and the episodes in flight, and
rerunning the same command completes the grid without recomputing or duplicating anything.
Each stage folder holds ``spec.json``, what its training depends on; a rerun whose settings
differ there is refused, never mixed in. Tables, CSV and plots are regenerated from all
records at the end of every run.

Layout under ``--out`` (stage 1 is shared by both sweeps when they share ``--out``;
``<suites>`` is the suites of the training demos, joined by ``+``)::

    train/<suites>/<config>/<mode>/frac<F>/seed<S>/stage1-<steps>[-wrist][-bf16]/
    train/<suites>/<config>/<mode>/frac<F>/seed<S>/stage2-<steps>[-every<N>][-h<H>][-wrist][-proprio][-bf16]/

``--stage2-data`` trains stage 2 on other demo folders than stage 1 (e.g. clean + DART demos
after a world model on the DART ones), ``--phases`` sets its samples per keyframe interval,
``--history`` its (v, a) pairs per sample, and ``--holdout-every`` holds demos out (as
``train --holdout-every``); each is in the ``spec.json`` it applies to, so a folder trained
otherwise is refused.
    ablations/<suite>/results/*.jsonl, ablations.md, episodes.csv
    convergence/<suite>/results/*.jsonl, convergence.csv, convergence.png, convergence.md
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from flowvla_bench.models.flowvla.config import AGENT_OF_MODE

logger = logging.getLogger(__name__)


# ------------------------------------------------------------------ the budget
@dataclass
class Budget:
    """Everything a sweep's cells share: data, tokenizers, training and evaluation budget."""

    suite: str  # the suite evaluated
    config: str = "mini"
    data: Path | list[Path] | None = None  # demo folder(s) trained on (None: data/<suite>)
    stage2_data: list[Path] | None = None  # stage 2's demo folders (None: the same as stage 1's)
    phases: int | None = None  # stage-2 samples per keyframe interval (None: the config's)
    history: int | None = None  # stage-2 (v, a) pairs per sample (None: the config's)
    holdout_every: int = 0  # every n-th demo of each file held out (validation loss)
    vq: Path = Path("ckpt/vq-mini")
    fast: Path | None = None  # None: ckpt/fast-<suite>
    stage1_steps: int | None = None  # None: the named config's
    stage2_steps: int | None = None
    batch_size: int | None = None
    save_every: int = 100
    trials: int = 50  # per task; trial i is fixed initial state i * trial_stride
    trial_stride: int = 1
    tasks: list[int] | None = None  # None: every task of the suite
    workers: int = 1
    threads: int = 1
    max_steps: int | None = None  # episode step limit override (tests only; recorded)
    proprio: bool = False  # stage 2 also reads binned proprio tokens (see docs/flowvla.md)
    wrist: bool = False  # every observation also has the eye-in-hand image
    precision: str = "fp32"  # "bf16": training autocasts matmuls to bfloat16

    @property
    def data_dirs(self) -> list[Path]:
        data = self.data or f"data/{self.suite}"
        return [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]

    def stage_dirs(self, stage: int) -> list[Path]:
        """The demo folders stage ``stage`` trains on."""
        return [Path(d) for d in self.stage2_data] if stage == 2 and self.stage2_data \
            else self.data_dirs

    @cached_property
    def trained_on(self) -> str:
        """The suites of the training demos, joined by ``+`` (several: joint training)."""
        from flowvla_bench.data.layout import dataset_suites, demo_files

        return "+".join(dataset_suites(demo_files(self.data_dirs)))

    @property
    def fast_dir(self) -> Path:
        return Path(self.fast or f"ckpt/fast-{self.suite}")

    def steps(self, stage: int) -> int:
        from flowvla_bench.models.flowvla.config import FlowVLAConfig

        given = self.stage1_steps if stage == 1 else self.stage2_steps
        return int(given or FlowVLAConfig.named(self.config).steps)

    def task_list(self) -> list[int]:
        from flowvla_bench.envs.suites import get_suite

        n = len(get_suite(self.suite).task_names)
        tasks = list(range(n)) if self.tasks is None else list(self.tasks)
        bad = [t for t in tasks if not 0 <= t < n]
        if bad:
            raise ValueError(f"--tasks {bad} out of range: {self.suite} has tasks 0..{n - 1}")
        return tasks

    def check(self) -> None:
        from flowvla_bench.envs.suites import INIT_STATES_PER_TASK, get_suite
        from flowvla_bench.harness.runner import trial_states

        suite = get_suite(self.suite)  # first: an unknown suite names the valid ones
        for flag, path in (*(("--data", d) for d in self.data_dirs),
                           *(("--stage2-data", d) for d in self.stage2_data or ()),
                           ("--vq", self.vq), ("--fast", self.fast_dir)):
            if not Path(path).exists():
                raise ValueError(f"{flag} {path} does not exist")
        trial_states(self.trials, self.trial_stride,
                     getattr(suite, "init_states_per_task", INIT_STATES_PER_TASK),
                     self.suite)
        self.task_list()

    @cached_property
    def hashes(self) -> dict[int, dict[str, str]]:
        """Per stage: its data hash, and the VQ and FAST hashes (computed once per sweep)."""
        from flowvla_bench.data.layout import demo_files
        from flowvla_bench.models.flowvla.dataset import data_hash
        from flowvla_bench.provenance import checkpoint_hash

        tokenizers = {"vq_hash": checkpoint_hash(Path(self.vq)),
                      "fast_hash": checkpoint_hash(self.fast_dir)}
        one = data_hash(demo_files(self.data_dirs))
        two = data_hash(demo_files(self.stage_dirs(2))) if self.stage2_data else one
        return {1: {"data_hash": one, **tokenizers}, 2: {"data_hash": two, **tokenizers}}

    def statement(self) -> str:
        """The budget in one line, for tables and plots."""
        tasks = "all tasks" if self.tasks is None else f"tasks {self.tasks}"
        limit = f", step limit {self.max_steps}" if self.max_steps else ""
        inputs = "".join(f", {name}" for name in self.inputs)
        precision = f", {self.precision} training" if self.precision != "fp32" else ""
        stride = (f" (initial states 0, {self.trial_stride}, {2 * self.trial_stride}, ...)"
                  if self.trial_stride > 1 else "")
        stage2 = (f" on {' + '.join(map(str, self.stage2_data))}" if self.stage2_data else "") \
            + (f" ({self.phases} phases)" if self.phases else "") \
            + (f", history {self.history}" if self.history else "") \
            + (f", every {self.holdout_every}th demo held out" if self.holdout_every else "")
        return (f"config {self.config}, stage 1 {self.steps(1)} steps, stage 2 "
                f"{self.steps(2)} steps{stage2}{inputs}{precision}, trials per task "
                f"{self.trials}{stride} on {tasks}{limit}")

    @property
    def stage2_overrides(self) -> dict[str, int]:
        """The stage-2 config fields the budget sets (only those given)."""
        return {k: v for k, v in (("phases", self.phases), ("history", self.history)) if v}

    @property
    def inputs(self) -> list[str]:
        """The optional observation inputs that are on, e.g. ``["proprio"]``."""
        return [name for name in ("wrist", "proprio") if getattr(self, name)]


def add_budget_args(p: argparse.ArgumentParser, default_out: str = "runs/sweeps",
                    suite: bool = True) -> None:
    """The budget's flags; ``suite=False`` leaves ``--suite`` to the script (several)."""
    if suite:
        p.add_argument("--suite", required=True)
    p.add_argument("--config", default="mini", help="FlowVLA size: tiny, mini, base")
    p.add_argument("--data", nargs="+", help="HDF5 demo folders with flow, several for joint "
                   "training (default data/<suite>)")
    p.add_argument("--stage2-data", nargs="+", help="stage 2's demo folders (default: --data's)"
                   ", e.g. clean + DART demos after stage 1 on the DART ones")
    p.add_argument("--phases", type=int, help="stage-2 samples per keyframe interval "
                   "(default: the config's; 10 = a sample at every step)")
    p.add_argument("--history", type=int, help="stage-2 (v, a) pairs per sample (default: the "
                   "config's)")
    p.add_argument("--holdout-every", type=int, default=0, help="hold every n-th demo of each "
                   "file out of training, for the validation loss (0: none)")
    p.add_argument("--vq", default="ckpt/vq-mini", help="VQ tokenizer directory")
    p.add_argument("--fast", help="FAST tokenizer directory (default ckpt/fast-<suite>)")
    p.add_argument("--stage1-steps", type=int, help="default: the config's steps")
    p.add_argument("--stage2-steps", type=int, help="default: the config's steps")
    p.add_argument("--batch-size", type=int, help="default: the config's")
    p.add_argument("--save-every", type=int, default=100,
                   help="resumable checkpoint every N steps")
    p.add_argument("--trials", type=int, default=50,
                   help="evaluation trials per task (trial i = fixed initial state i)")
    p.add_argument("--trial-stride", type=int, default=1,
                   help="trial i uses fixed initial state i * stride instead")
    p.add_argument("--tasks", type=int, nargs="+", help="task indices (default: all)")
    p.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads for training")
    p.add_argument("--proprio", action="store_true",
                   help="stage 2 also reads binned proprio tokens")
    p.add_argument("--wrist", action="store_true",
                   help="every observation also has the eye-in-hand image")
    p.add_argument("--precision", choices=["fp32", "bf16"], default="fp32",
                   help="bf16: training autocasts matmuls to bfloat16")
    p.add_argument("--max-steps", type=int, help=argparse.SUPPRESS)  # tests: step limit
    p.add_argument("--out", default=default_out, help="sweep root folder")


def budget_from_args(ns: argparse.Namespace) -> Budget:
    budget = Budget(suite=ns.suite, config=ns.config, data=ns.data and [Path(d) for d in ns.data],
                    stage2_data=ns.stage2_data and [Path(d) for d in ns.stage2_data],
                    phases=ns.phases, history=ns.history, holdout_every=ns.holdout_every,
                    vq=Path(ns.vq), fast=ns.fast and Path(ns.fast),
                    stage1_steps=ns.stage1_steps, stage2_steps=ns.stage2_steps,
                    batch_size=ns.batch_size, save_every=ns.save_every, trials=ns.trials,
                    trial_stride=ns.trial_stride,
                    tasks=ns.tasks, workers=ns.workers, threads=ns.threads,
                    max_steps=ns.max_steps, proprio=ns.proprio, wrist=ns.wrist,
                    precision=ns.precision)
    budget.check()
    return budget


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that ran this sweep, as recorded in every record."""
    argv = sys.argv if argv is None else argv
    return "python " + " ".join(shlex.quote(a) for a in argv)


# ------------------------------------------------------------------ cells and training
@dataclass(frozen=True)
class Cell:
    mode: str
    seed: int
    fraction: float = 1.0

    @property
    def agent(self) -> str:
        return AGENT_OF_MODE[self.mode]

    @property
    def name(self) -> str:
        return f"{self.mode}/frac{self.fraction:g}/seed{self.seed}"

    def folder(self, root: Path, budget: Budget) -> Path:
        return Path(root) / "train" / budget.trained_on / budget.config / self.name


def trained_step(out: Path) -> int:
    """The step of ``out/last`` (0 when there is none yet)."""
    trainer = Path(out) / "last" / "trainer.json"
    return int(json.loads(trainer.read_text())["step"]) if trainer.is_file() else 0


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _claim(out: Path, spec: dict[str, Any]) -> None:
    """Write ``out/spec.json``, or check that the one there is the same."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "spec.json"
    if path.is_file():
        old = json.loads(path.read_text())
        diff = {k: (old.get(k), v) for k, v in spec.items() if old.get(k) != v}
        if diff:
            raise ValueError(f"{out} was trained with other settings "
                             + ", ".join(f"{k}: {a!r} there, {b!r} now"
                                         for k, (a, b) in diff.items())
                             + "; give another --out, or delete that folder")
        return
    _write_json(path, spec)


def train_stage(budget: Budget, cell: Cell, stage: int, out: Path, init: Path | None = None,
                eval_every: int = 0) -> Path:
    """Train (or finish training) one stage; returns its ``last`` checkpoint. A stage
    already at its step count is left alone."""
    from flowvla_bench.models.flowvla.train import TrainArgs, train
    from flowvla_bench.provenance import checkpoint_hash

    steps = budget.steps(stage)
    spec = {"stage": stage, "suite": budget.trained_on, "config": budget.config, "mode": cell.mode,
            "seed": cell.seed, "data_fraction": cell.fraction, "steps": steps,
            "batch_size": budget.batch_size, "eval_every": eval_every, **budget.hashes[stage],
            "init_hash": checkpoint_hash(init) if init else None}
    # only what is on: folders trained before these options existed still match
    inputs = [name for name in budget.inputs if stage == 2 or name == "wrist"]
    spec.update({name: True for name in inputs})
    if budget.precision != "fp32":
        spec["precision"] = budget.precision
    if stage == 2:
        spec.update(budget.stage2_overrides)
    if budget.holdout_every:
        spec["holdout_every"] = budget.holdout_every
    _claim(out, spec)
    done = trained_step(out)
    if done == steps:
        logger.info("%s stage %d: finished (%d steps), skipped", cell.name, stage, steps)
        return out / "last"
    if done > steps:
        raise ValueError(f"{out}/last is at step {done}, past the {steps} steps asked for")
    logger.info("%s stage %d: training %s (from step %d of %d)", cell.name, stage, out,
                done, steps)
    return train(TrainArgs(stage=stage, data=budget.stage_dirs(stage), vq=Path(budget.vq),
                           fast=budget.fast_dir, out=out, config=budget.config,
                           mode=cell.mode, seed=cell.seed, data_fraction=cell.fraction,
                           init=init, steps=steps, batch_size=budget.batch_size,
                           save_every=budget.save_every, eval_every=eval_every,
                           holdout_every=budget.holdout_every,
                           threads=budget.threads, wrist=budget.wrist,
                           proprio=budget.proprio and stage == 2, precision=budget.precision,
                           overrides=(budget.stage2_overrides or None) if stage == 2 else None))


def train_cell(budget: Budget, cell: Cell, root: Path, eval_every: int = 0) -> Path:
    """Stage 1, then stage 2 from it; returns the stage-2 folder."""
    base = cell.folder(root, budget)
    wrist = "-wrist" if budget.wrist else ""
    precision = f"-{budget.precision}" if budget.precision != "fp32" else ""
    stage1 = train_stage(budget, cell, 1, base / f"stage1-{budget.steps(1)}{wrist}{precision}")
    name = (f"stage2-{budget.steps(2)}" + (f"-every{eval_every}" if eval_every else "")
            + (f"-h{budget.history}" if budget.history else "")
            + "".join(f"-{name}" for name in budget.inputs) + precision)
    train_stage(budget, cell, 2, base / name, init=stage1, eval_every=eval_every)
    return base / name


def step_checkpoints(stage2: Path, steps: int, every: int) -> list[Path]:
    """The ``step_N`` checkpoints ``--eval-every`` wrote, in order (all must exist)."""
    wanted = [Path(stage2) / f"step_{s:06d}" for s in range(every, steps + 1, every)]
    missing = [str(p) for p in wanted if not (p / "model.safetensors").is_file()]
    if missing:
        raise ValueError(f"missing step checkpoints {missing}: the stage-2 run did not "
                         "finish; rerun the sweep")
    return wanted


# ------------------------------------------------------------------ evaluation
def evaluate(budget: Budget, cell: Cell, checkpoint: Path, out: Path, command: str,
             sweep: str, variants: Sequence[str | None] = (None,)) -> list[dict[str, Any]]:
    """Run the harness on one checkpoint (only the episodes not yet recorded in ``out``),
    in each of ``variants`` (None: the default scene); every record also carries the
    training provenance of the checkpoint (the runner adds its ``data_hash`` and
    ``train_git_sha``)."""
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.runner import RunConfig, run

    checkpoint = Path(checkpoint)
    meta = json.loads((checkpoint / "meta.json").read_text())
    config = json.loads((checkpoint / "config.json").read_text())
    extra = {"sweep": sweep, "train_mode": cell.mode, "data_fraction": cell.fraction,
             "train_step": int(config["step"]), "train_config": budget.config,
             "vq_hash": meta["vq_hash"], "fast_hash": meta["fast_hash"],
             "stage1_hash": meta.get("init_hash"), "budget": budget.statement()}
    spec = load_spec(cell.agent, checkpoint=str(checkpoint), train_seed=cell.seed)
    return run(RunConfig(spec=spec, suite=budget.suite, tasks=budget.task_list(),
                         trials=budget.trials, trial_stride=budget.trial_stride,
                         variants=list(variants),
                         workers=budget.workers, out=Path(out),
                         max_steps=budget.max_steps, command=command, extra=extra))


def write_text(path: Path, text: str | bytes) -> None:
    """Replace ``path`` atomically (a kill leaves the old file or the new one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(text, bytes):
        tmp.write_bytes(text)
    else:
        tmp.write_text(text)
    os.replace(tmp, path)


def publish(results: Path, board: Path) -> list[Path]:
    """Copy the sweep's record files into ``board/results/`` (whole files, replacing those of
    the same name, so publishing twice changes nothing) and rebuild the leaderboard."""
    from flowvla_bench.experiments.pages import PAPER_PAGES
    from flowvla_bench.harness.leaderboard import build

    for src in sorted(Path(results).glob("*.jsonl")):
        write_text(Path(board) / "results" / src.name, src.read_bytes())
    return build(Path(board), (PAPER_PAGES,))
