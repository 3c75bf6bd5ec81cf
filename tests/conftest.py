import os
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))  # the independent reference solver
torch.set_num_threads(1)  # small networks: the default thread count is several times slower here

from hypothesis import settings  # noqa: E402

# The same examples on every run: a property test that fails, fails for everyone, and CI
# never lands or rejects a change by the luck of the draw.
settings.register_profile("reproducible", derandomize=True, print_blob=True)
settings.load_profile("reproducible")


@pytest.fixture
def realtime_allowed():
    """Skips a test that needs this process to run threads at SCHED_FIFO (Linux, with the right to)."""
    from pam_gym.hardware.realtime import RealtimeThreads

    if not hasattr(os, "SCHED_FIFO"):
        pytest.skip("no SCHED_FIFO on this platform")
    try:
        RealtimeThreads(1)
    except PermissionError:
        pytest.skip("this process may not use SCHED_FIFO (not root, no CAP_SYS_NICE, RLIMIT_RTPRIO 0)")
