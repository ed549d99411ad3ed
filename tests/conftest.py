import gc
import os

import pytest

import mcengine._alloc  # first: it sets MKL_CBWR before torch loads MKL
import torch
from mcengine.turbulence import screens

# The suite runs on 2 shared cores; keep torch from oversubscribing them.
torch.set_num_threads(int(os.environ.get("MCENGINE_TEST_THREADS", "2")))

# Tests call the CLI's ``run`` in this process; its allocator tuning (keep every freed block,
# mcengine._alloc) belongs to a process that runs one experiment and exits. Applied to the
# pytest process it kept each test's peak heap for every later test: 8.85 GB resident for the
# whole suite. Subprocesses the tests start (the CLI, dask workers) still apply it.
mcengine._alloc.keep_freed_memory = lambda: False



@pytest.fixture(autouse=True, scope="module")
def _return_freed_memory():
    """After each test file: drop its cycles, its cached strip spectra (``screens._amplitude``
    keeps the last two, up to 0.5 GB) and hand glibc's free heap back to the kernel, so one
    file's peak does not stay resident under the next."""
    yield
    screens._amplitude.cache_clear()
    gc.collect()
    mcengine._alloc.release_freed_memory()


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
