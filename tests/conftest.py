import os

import torch

# Tests use small tensors: one intra-op thread avoids oversubscription on small CI machines.
torch.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")
