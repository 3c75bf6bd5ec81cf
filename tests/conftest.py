import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))  # the independent reference solver
torch.set_num_threads(1)  # small networks: the default thread count is several times slower here
