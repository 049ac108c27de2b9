"""World-model rollouts and their evaluation (``imagine``, ``eval-world-model``).

Tiny stage-1 models are trained on the synthetic moving-square suite of
``test_flowvla_train`` and rolled out from its demos.
"""

import subprocess
import sys

import numpy as np
import pytest
from test_flowvla_train import SIZE, args, synthetic, write_synthetic_suite  # noqa: F401

from flowvla_bench.data.flowmap import endpoint_error
from flowvla_bench.experiments.pages import PAPER_PAGES
from flowvla_bench.harness.leaderboard import load_results, render
from flowvla_bench.harness.results import read_records
from flowvla_bench.models.flowvla.model import CheckpointError
from flowvla_bench.models.flowvla.train import train
from flowvla_bench.models.flowvla.world_model import (
    REFERENCES,
    Imaginer,
    evaluate,
    load_demos,
    starts_of,
)

H = 3


@pytest.fixture(scope="module")
def world_models(synthetic, tmp_path_factory):  # noqa: F811
    return {mode: train(args(synthetic, tmp_path_factory.mktemp(mode), stage=1, steps=20,
                             mode=mode))
            for mode in ("full", "no_cot")}


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    """Demos the models never saw (written to their own folder)."""
    return tmp_path_factory.mktemp("held_out")


@pytest.fixture(scope="module")
def held_out_files(held_out):
    return write_synthetic_suite(held_out / "suite", demos=1)


def test_rollouts_are_visual_codes_and_only_full_predicts_flow(world_models, held_out_files):
    demo = load_demos(held_out_files)[0]
    for mode, ckpt in world_models.items():
        im = Imaginer(ckpt)
        first = im.vq.encode(demo.frames[:1]).numpy()[0]
        frames, flows = im.rollout(demo.instruction, first, H)
        assert frames.shape == (H, im.n)
        assert frames.min() >= 0 and frames.max() < im.vq.codebook_size
        if mode == "full":
            assert flows.shape == (H, im.n) and im.predicts_flow
        else:
            assert flows is None and not im.predicts_flow
        again, _ = im.rollout(demo.instruction, first, H)
        assert np.array_equal(frames, again), "greedy rollouts are deterministic"


def test_rollouts_longer_than_the_training_window_slide_it(world_models, held_out_files):
    im = Imaginer(world_models["full"])
    assert im.cfg.keyframes_per_sample == 2  # tiny: v0 f0 v1
    demo = load_demos(held_out_files)[0]
    frames, flows = im.rollout(demo.instruction, im.vq.encode(demo.frames[:1]).numpy()[0], 5)
    assert len(frames) == len(flows) == 5


def test_evaluate_reports_every_horizon_and_the_references(world_models, held_out_files):
    demos = load_demos(held_out_files)
    ims = {"flowvla": Imaginer(world_models["full"]),
           "flowvla-no-cot": Imaginer(world_models["no_cot"])}
    res = evaluate(ims, demos, H, starts_per_demo=2, progress=False)
    assert set(res) == {*ims, *REFERENCES}
    n = sum(len(starts_of(len(d.frames), H, 2)) for d in demos)
    for name, r in res.items():
        assert r["n"] == n
        for m in ("flow_epe", "psnr", "ssim"):
            assert len(r[m]) == H and np.all(np.isfinite(r[m])), (name, m)
    assert res["flowvla-no-cot"]["flow_source"] == "DIS on predicted frames"
    assert res["flowvla"]["flow_source"] == "predicted flow tokens"
    # copying the last frame predicts zero flow: its EPE is the exact flow's mean magnitude
    per_start = [endpoint_error(np.zeros_like(x.flows[t:t + 1]), x.flows[t:t + 1],
                                x.masks[t:t + 1])["epe_valid_px"]
                 for x in demos for t in starts_of(len(x.frames), H, 2)]
    assert res["copy-last-frame"]["flow_epe"][0] == pytest.approx(np.mean(per_start))
    assert np.mean(per_start) > 0


def test_stage2_checkpoints_are_refused(synthetic, world_models, tmp_path):  # noqa: F811
    last = train(args(synthetic, tmp_path, stage=2, steps=2, init=world_models["full"]))
    with pytest.raises(CheckpointError, match="stage-2"):
        Imaginer(last)


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "flowvla_bench.cli", *argv],
                          capture_output=True, text=True)


def test_cli_records_feed_the_leaderboard_and_a_rerun_replaces_them(
        world_models, held_out, held_out_files, synthetic, tmp_path):  # noqa: F811
    out = tmp_path / "results" / "world_model_synthetic.jsonl"
    cmd = ["eval-world-model", "--ckpt", str(world_models["full"]), str(world_models["no_cot"]),
           "--data", str(held_out / "suite"), "--suite", "synthetic", "--horizon", str(H),
           "--starts", "1", "--out", str(out), "--plot", str(tmp_path / "drift.png"),
           "--threads", "1"]
    for _ in range(2):
        done = _cli(*cmd)
        assert done.returncode == 0, done.stderr[-2000:]
    records = read_records(out).records
    assert len(records) == 4 * 3 * H, "a rerun replaces its records, it does not add"
    assert (tmp_path / "drift.png").stat().st_size > 0
    page = render(load_results(tmp_path)[0], (PAPER_PAGES,))["world_model.md"]
    flowvla = [ln for ln in page.splitlines() if "| FlowVLA |" in ln][0]
    value = next(r["value"] for r in records if r["agent"] == "flowvla"
                 and r["metric"] == "psnr" and r["horizon"] == 1)
    assert f"{value:.3f}" in flowvla and "not run" not in flowvla
    # the training data is refused: a world model is judged on demos it never saw
    done = _cli(*cmd[:4], "--data", str(synthetic[0]), "--suite", "synthetic")
    assert done.returncode != 0 and "trained on" in done.stderr


def test_imagine_writes_a_strip(world_models, held_out, tmp_path):
    png = tmp_path / "strip.png"
    done = _cli("imagine", "--ckpt", str(world_models["full"]), "--data",
                str(held_out / "suite"), "--task", "1", "--steps", "3", "--out", str(png))
    assert done.returncode == 0, done.stderr[-2000:]
    import imageio.v3 as iio
    sheet = iio.imread(png)
    size = 2 * SIZE  # --scale 2
    assert sheet.shape == (4 * size, 4 * size, 3), "4 rows (real, predicted, flows) x v0 + 3"
