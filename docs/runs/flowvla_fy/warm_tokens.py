"""Fill stage 2's token cache (phases 10) for the given demo files, as train --stage 2 would."""
import sys
from pathlib import Path

import torch

from flowvla_bench.models.fast import FASTTokenizer
from flowvla_bench.models.flowvla import dataset as D
from flowvla_bench.models.vq import VQTokenizer
from flowvla_bench.provenance import checkpoint_hash

torch.set_num_threads(1)
vq_dir, fast_dir, *files = sys.argv[1:]
vq, fast = VQTokenizer.load(vq_dir), FASTTokenizer.load(fast_dir)
key = checkpoint_hash(Path(vq_dir)) + checkpoint_hash(Path(fast_dir))
eps = D.load_episodes([Path(f) for f in files], vq, fast, "agentview", False, 1.0, key, 25,
                      "train", 10)
print(len(files), "files,", len(eps), "episodes cached")
