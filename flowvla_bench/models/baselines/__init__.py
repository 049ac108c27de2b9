"""Baselines behind the agent interface: behaviour cloning (ResNet-18 + language), Diffusion
Policy (Chi et al.: 1D temporal U-Net over action chunks) and PPO on state observations.
See ``docs/baselines.md`` for the model card."""
