import os

import pytest
import torch

# The suite runs on 2 shared cores; keep torch from oversubscribing them.
torch.set_num_threads(int(os.environ.get("MCENGINE_TEST_THREADS", "2")))


@pytest.fixture
def repo_root():
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
