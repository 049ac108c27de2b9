#!/bin/bash
# lerobot's own training of ACT on the LiberoGoal export (15 clean + 15 DART demos per task), CPU, 2 threads
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=2 MKL_NUM_THREADS=2
exec /tmp/lrvenv/bin/lerobot-train \
  --dataset.repo_id=flowvla-bench/goal_15x2 --dataset.root=/tmp/lr/goal_15x2 \
  --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
  --policy.pretrained_backbone_weights=null \
  --policy.chunk_size=10 --policy.n_action_steps=10 \
  --policy.dim_model=256 --policy.n_heads=8 --policy.dim_feedforward=1024 \
  --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
  --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4 \
  --batch_size=8 --steps=2000 --save_freq=500 --log_freq=50 --eval_freq=0 --num_workers=0 --seed=0 \
  --wandb.enable=false --output_dir=/tmp/lr/act_goal_2000 --job_name=act_goal_15x2_2000
