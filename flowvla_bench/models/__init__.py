"""Models: tokenizers (VQ, FAST), FlowVLA and baselines, and their training."""
