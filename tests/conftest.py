import gc
import os
import tempfile

import pytest

try:
    import fcntl
except ImportError:            # Windows: no flock, so nothing keeps two large tests apart
    fcntl = None

import mcengine._alloc  # first: it sets MKL_CBWR before torch loads MKL

# The suite runs on 2 shared cores; keep torch from oversubscribing them.
_THREADS = int(os.environ.get("MCENGINE_TEST_THREADS", "2"))

# Tests call the CLI's ``run`` in this process; its allocator tuning (keep every freed block,
# mcengine._alloc) belongs to a process that runs one experiment and exits. Applied to the
# pytest process it kept each test's peak heap for every later test: 8.85 GB resident for the
# whole suite. Subprocesses the tests start (the CLI, dask workers) still apply it.
mcengine._alloc.keep_freed_memory = lambda: False


def pytest_configure(config):
    # pytest-xdist's controller runs no test: without torch it holds 0.05 GB, not 0.26 GB
    if getattr(config, "workerinput", None) is None and config.getoption("numprocesses", None):
        # its scheduler hands out the files in the order the workers collected them
        # (pytest_collection_modifyitems below), not largest file first
        config.option.loadscopereorder = False
        return
    import torch
    torch.set_num_threads(_THREADS)


def _release_memory():
    gc.collect()
    mcengine._alloc.release_freed_memory()


@pytest.fixture(autouse=True, scope="module")
def _return_freed_memory():
    """After each test file: drop its cycles, its cached strip spectra (``screens._amplitude``
    keeps the last two, up to 0.5 GB) and hand glibc's free heap back to the kernel, so one
    file's peak does not stay resident under the next."""
    yield
    from mcengine.turbulence import screens
    screens._amplitude.cache_clear()
    _release_memory()


@pytest.fixture
def repo_root():
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def one_thread():
    """Small batched kernels run faster on one torch thread on a loaded 2-core machine."""
    import torch
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# Under pytest-xdist (`-n 2`, the README's command) two tests run at once, one per core. A test
# marked `exclusive` (it holds more than ~0.8 GB at once, or it reads the host's load) runs
# while the other worker waits between tests, its freed heap handed back first: so two large
# tests never add up and the suite's peak stays near that of its largest test. Two flock(2) locks
# on files named by the run: `gate`, which a waiting exclusive test holds so that no other
# test starts, and `work`, shared by the others and held alone by an exclusive one.
_turnstile = {"files": None, "held": None}


def _lock(f, mode):
    """flock f; before blocking on another worker, return this one's freed heap."""
    try:
        fcntl.flock(f, mode | fcntl.LOCK_NB)
    except BlockingIOError:
        _release_memory()
        fcntl.flock(f, mode)


def _lock_files(config):
    run = getattr(config, "workerinput", {}).get("testrunuid")
    if run is None or fcntl is None:
        return None                                   # not an xdist worker: nothing to share
    if _turnstile["files"] is None:
        base = os.path.join(tempfile.gettempdir(), f"mcengine-tests-{run}")
        _turnstile["files"] = [open(f"{base}-{name}.lock", "a+") for name in ("gate", "work")]
    return _turnstile["files"]


def _exclusive(item):
    return item is not None and item.get_closest_marker("exclusive") is not None


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(session, config, items):
    """Under xdist, the files that hold exclusive tests first (most exclusive tests first),
    their exclusive tests first in each; then the other files, those with most tests first
    (xdist's own order). An exclusive test that starts while the other worker is inside a
    long ordinary test waits for it with a core idle; at the start of the run the other
    worker is mostly waiting for, or running, exclusive tests itself. Serial runs keep the
    files' order."""
    if getattr(config, "workerinput", None) is None:
        return
    files = {}
    for item in items:
        files.setdefault(item.nodeid.split("::")[0], []).append(item)

    def key(name):
        n = sum(_exclusive(i) for i in files[name])
        return (0, -n) if n else (1, -len(files[name]))
    items[:] = [i for name in sorted(files, key=key)
                for i in sorted(files[name], key=lambda i: not _exclusive(i))]


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    files = _lock_files(item.config)
    if files is None:
        return (yield)
    gate, work = files
    # the cores are shared out: an exclusive test has them all, the others one each
    import torch
    workers = int(item.config.workerinput.get("workercount", 1))
    torch.set_num_threads(_THREADS if _exclusive(item) else max(1, _THREADS // workers))
    if _exclusive(item):
        if _turnstile["held"] != "exclusive":          # consecutive ones keep it (a module's data)
            _lock(gate, fcntl.LOCK_EX)
            _lock(work, fcntl.LOCK_EX)
            _turnstile["held"] = "exclusive"
    else:
        _lock(gate, fcntl.LOCK_EX)                   # waits while an exclusive test waits or runs
        fcntl.flock(gate, fcntl.LOCK_UN)
        _lock(work, fcntl.LOCK_SH)
        _turnstile["held"] = "shared"
    try:
        return (yield)
    finally:
        shared = _turnstile["held"] == "shared"
        if shared or not _exclusive(nextitem):
            if shared:
                try:                   # is an exclusive test waiting? (it holds the gate)
                    fcntl.flock(gate, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:    # then this worker's heap goes back before it
                    _release_memory()      # starts, not under its first second (the governor test)
            fcntl.flock(work, fcntl.LOCK_UN)
            fcntl.flock(gate, fcntl.LOCK_UN)
            _turnstile["held"] = None


def pytest_sessionfinish(session):
    for f in _turnstile["files"] or ():
        f.close()
        try:
            os.unlink(f.name)
        except OSError:
            pass
