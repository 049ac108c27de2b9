#!/bin/bash
# lerobot's own training of ACT on the export (CPU, niced, one thread)
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec nice -n 15 /tmp/lrvenv/bin/lerobot-train \
  --dataset.repo_id=flowvla-bench/spatial_2x5 --dataset.root=/tmp/roundtrip/spatial_2x5 \
  --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
  --policy.pretrained_backbone_weights=null \
  --policy.chunk_size=10 --policy.n_action_steps=10 \
  --policy.dim_model=128 --policy.n_heads=4 --policy.dim_feedforward=512 \
  --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
  --batch_size=4 --steps=300 --save_freq=300 --log_freq=10 --eval_freq=0 --num_workers=0 \
  --wandb.enable=false --output_dir=/tmp/roundtrip/train_act300 --job_name=act_spatial_2x5_300
