import os

import pytest
import torch

import mcengine._alloc as _alloc

# The suite runs on 2 shared cores; keep torch from oversubscribing them.
torch.set_num_threads(int(os.environ.get("MCENGINE_TEST_THREADS", "2")))

# The engine keeps freed large blocks resident for the rest of its process (mcengine/_alloc.py:
# a speed setting, it changes no number). In the suite's one long process that stacked every
# test's transient peak on the last ones (5.8 GB peak RSS); runs in subprocesses still use it.
_alloc.keep_freed_memory = lambda: False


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
