import os

import pytest
import torch

# The suite runs on 2 shared cores; keep torch from oversubscribing them.
torch.set_num_threads(int(os.environ.get("MCENGINE_TEST_THREADS", "2")))


@pytest.fixture
def repo_root():
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def one_thread():
    """Small batched kernels run faster on one torch thread on a loaded 2-core machine."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
