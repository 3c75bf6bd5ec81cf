import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))  # the independent reference solver
torch.set_num_threads(1)  # small networks: the default thread count is several times slower here

from hypothesis import settings  # noqa: E402

# The same examples on every run: a property test that fails, fails for everyone, and CI
# never lands or rejects a change by the luck of the draw.
settings.register_profile("reproducible", derandomize=True, print_blob=True)
settings.load_profile("reproducible")
