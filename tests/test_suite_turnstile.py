"""The suite's own guarantee under pytest-xdist (tests/conftest.py): a test marked `exclusive`
runs while no other test does, so two large tests never hold their memory at once."""
import importlib.util
import json
import os
import shutil
import subprocess
import sys

import pytest

_TESTS = '''
import json, os, time
import pytest

def _run(name):
    t0 = time.monotonic()
    time.sleep(0.4)
    with open(os.environ["TURNSTILE_LOG"], "a") as f:
        f.write(json.dumps([name, os.environ.get("PYTEST_XDIST_WORKER"), t0,
                            time.monotonic()]) + "\\n")

@pytest.mark.parametrize("i", range(8))
def test_ordinary(i):
    _run(f"ordinary{i}")

@pytest.mark.exclusive
@pytest.mark.parametrize("i", range(3))
def test_large(i):
    _run(f"large{i}")
'''


@pytest.mark.skipif(importlib.util.find_spec("xdist") is None
                    or importlib.util.find_spec("fcntl") is None, reason="needs pytest-xdist, flock")
@pytest.mark.exclusive
def test_exclusive_tests_overlap_no_other_test(tmp_path):
    shutil.copy(os.path.join(os.path.dirname(__file__), "conftest.py"), tmp_path)
    (tmp_path / "test_generated.py").write_text(_TESTS)
    log = tmp_path / "log.jsonl"
    env = dict(os.environ, TURNSTILE_LOG=str(log))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-n", "2", str(tmp_path)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    runs = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(runs) == 11
    assert len({worker for _, worker, _, _ in runs}) == 2, "the two workers both ran tests"
    for name, _, t0, t1 in runs:
        if name.startswith("large"):
            for other, _, s0, s1 in runs:
                if other != name:
                    assert s1 <= t0 or s0 >= t1, f"{other} ran while {name} did"
    ordinary = [r for r in runs if r[0].startswith("ordinary")]
    together = any(a[1] != b[1] and a[2] < b[3] and b[2] < a[3]
                   for a in ordinary for b in ordinary)
    assert together, "ordinary tests still run two at a time"
