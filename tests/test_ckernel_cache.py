"""The compiled-kernel cache never loads code another user could have written, rebuilds a
damaged library instead of crashing, builds once under a lock, and reports a missing $CC."""
import multiprocessing
import os
import stat
import subprocess
import sys

import pytest
import torch

from mcengine.predictors import ckernel

f64 = torch.float64
needs_cc = pytest.mark.skipif(ckernel._compiler() is None, reason="no C compiler")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder and fresh module state (compiler looked up again)."""
    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path))
    for name in ("_CACHE", "_ERRORS"):
        monkeypatch.setattr(ckernel, name, {})
    monkeypatch.setattr(ckernel, "_WARNED", set())
    monkeypatch.setattr(ckernel, "_COMPILER", [])
    monkeypatch.setattr(ckernel, "_COMPILER_WHY", [])
    return tmp_path / "kernels"


def _lib(folder, n):
    (lib,) = folder.glob(f"rls_double_{n}_*.so")
    return lib


@needs_cc
def test_cache_folder_is_private_and_library_has_a_checksum(cache):
    lib = ckernel._build(6, f64)                   # built, not loaded: this process maps nothing
    assert stat.S_IMODE(os.stat(cache).st_mode) == 0o700
    assert ckernel._verified(lib) is None
    assert lib.with_name(lib.name + ".sha256").read_text().strip() == ckernel._digest(lib)


@needs_cc
@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_damaged_library_is_rebuilt_not_loaded(cache, damage):
    lib = ckernel._build(6, f64)
    good = lib.read_bytes()
    data = bytearray(good)
    if damage == "truncate":
        data = data[:100]                          # dlopen of this dies with SIGBUS
    else:
        data[len(data) // 2] ^= 1
    lib.write_bytes(bytes(data))
    with pytest.warns(RuntimeWarning, match=r"not loading the cached RLS kernel: .*does not "
                                            r"match its recorded checksum.*rebuilding it"):
        again = ckernel._build(6, f64)
    assert again == lib and ckernel._verified(lib) is None and len(lib.read_bytes()) == len(good)


@pytest.mark.slow
@needs_cc
def test_truncated_library_does_not_take_a_process_down(cache, repo_root):
    """End to end in a child: the library of the right name, cut short, then a run."""
    lib = ckernel._build(6, f64)
    lib.write_bytes(lib.read_bytes()[:100])
    code = ("import torch; from mcengine.predictors import ckernel as c; "
            "fn = c.rls_kernel(6, torch.float64); print('ok' if fn else 'none')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=repo_root,
                          env={**os.environ, "MCENGINE_CACHE": str(cache.parent)})
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


@needs_cc
@pytest.mark.parametrize("plant", ["other owner", "world-writable", "group-writable", "symlink"])
def test_planted_library_is_never_loaded(cache, plant, tmp_path):
    lib = ckernel._build(6, f64)
    if plant == "other owner":
        if os.geteuid() != 0:
            pytest.skip("needs root to give a file to another uid")
        os.chown(lib, 12345, -1)
        why = "owned by uid 12345, not by you"
    elif plant == "world-writable":
        os.chmod(lib, 0o777)
        why = "is writable by others"
    elif plant == "group-writable":
        os.chmod(lib, 0o770)
        why = "is writable by its group"
    else:
        target = tmp_path / "elsewhere.so"
        target.write_bytes(lib.read_bytes())
        lib.unlink()
        lib.symlink_to(target)
        why = "is not a regular file"
    assert why in ckernel._verified(lib)
    with pytest.warns(RuntimeWarning, match=why):
        ckernel._build(6, f64)
    st = os.lstat(lib)
    assert stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
    assert not st.st_mode & 0o022 and ckernel._verified(lib) is None


@needs_cc
@pytest.mark.parametrize("plant", ["world-writable", "other owner"])
def test_cache_folder_another_user_can_write_is_refused(cache, plant):
    cache.mkdir(parents=True)
    if plant == "world-writable":
        os.chmod(cache, 0o777)
        why = "is writable by others"
    else:
        if os.geteuid() != 0:
            pytest.skip("needs root to give a folder to another uid")
        os.chown(cache, 12345, -1)
        why = "is owned by uid 12345"
    assert ckernel.rls_kernel(6, f64, warn=False) is None
    msg = ckernel._ERRORS[(6, f64)]
    assert why in msg and "refusing to load code from it" in msg and "MCENGINE_CACHE" in msg
    assert not list(cache.glob("*.so"))


def test_cc_that_does_not_exist_is_reported_not_replaced(cache, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert ckernel._compiler() is None
    assert ckernel.rls_kernel(6, f64, warn=False) is None
    assert ckernel._ERRORS[(6, f64)] == "$CC='/nonexistent/cc' is not an executable compiler"
    assert "/nonexistent/cc" in ckernel.compiler_tag()
    with pytest.warns(RuntimeWarning) as rec:     # "auto": one warning, once
        ckernel.rls_kernel(6, f64)
        ckernel.rls_kernel(6, f64)
    assert len(rec) == 1 and "using the torch block update" in str(rec[0].message)


def test_compiled_without_a_compiler_is_exactly_one_line(tmp_path, monkeypatch, capsys, cache):
    from mcengine.cli import main

    monkeypatch.setenv("CC", "/nonexistent")
    f = tmp_path / "k.yaml"
    f.write_text("name: k\nsystem: {n: 6}\nwind: {model: constant, duration: 0.02}\n"
                 "ensemble: {realisations: 1}\nanalysis: {window: [0.005, 0.02]}\n"
                 "predictors: [{name: f, kind: rls, spatial: 1, temporal: 2}]\n"
                 "runtime: {kernel: compiled, progress: false, threads: 1}\n")
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mcengine: error: runtime.kernel:"), err
    assert "/nonexistent" in err
    assert not (tmp_path / "out").exists()


def _build_in_child(barrier, n):
    barrier.wait()
    ckernel._build(n, f64)


@needs_cc
def test_processes_starting_together_compile_once(cache, tmp_path, monkeypatch):
    log = tmp_path / "cc.log"
    wrapper = tmp_path / "cc"
    wrapper.write_text(f"#!/bin/sh\ncase \" $* \" in *' -o '*) echo x >> {log};; esac\n"
                       f"exec {ckernel._compiler()[0]} \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    monkeypatch.setattr(ckernel, "_COMPILER", [])
    monkeypatch.setattr(ckernel, "_COMPILER_WHY", [])
    ckernel._compiler()                            # looked up once, inherited by the children
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(4)
    procs = [ctx.Process(target=_build_in_child, args=(barrier, 5)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0] * 4
    assert log.read_text().count("x") == 1
    assert ckernel._verified(_lib(cache, 5)) is None
