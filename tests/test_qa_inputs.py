"""Inputs a hostile user tried (QA pass): each is refused in one line before anything is written."""
import yaml

from mcengine.cli import main

TINY = {"name": "tiny", "system": {"n": 8, "noise_ratio": 0.02},
        "atmosphere": {"r0": 0.13, "L0": 24.0},
        "wind": {"model": "constant", "speed": 10.0, "duration": 0.1},
        "ensemble": {"realisations": 1, "seed": 1},
        "predictors": [{"name": "zoh", "kind": "classical", "spatial": 1, "temporal": 1,
                        "train": 0.05}],
        "outputs": {"figures": False}, "runtime": {"threads": 1, "progress": False}}


def test_oversampling_without_hcipy_is_refused_not_ignored(tmp_path, capsys):
    doc = dict(TINY, atmosphere={"r0": 0.13, "L0": 24.0, "backend": "torch",
                                 "oversampling": 2})
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("mcengine: error: atmosphere.oversampling: expected 1 with backend 'torch' "
                   "(it sets hcipy's pixels per pitch), got 2")
    assert not out.exists()


def test_a_yaml_list_or_scalar_is_one_line_not_a_traceback(tmp_path, capsys):
    for text, got in [("- 1\n- 2\n", "[1, 2]"), ("hello\n", "'hello'")]:
        path = tmp_path / "exp.yaml"
        path.write_text(text)
        assert main(["run", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith(f"exp.yaml: expected a YAML mapping of sections, got {got}"), err
        assert len(err.splitlines()) == 1


def test_an_interrupted_report_file_leaves_the_previous_one(tmp_path):
    from mcengine.plots import _replace_into

    path = tmp_path / "summary.md"
    path.write_text("old\n")

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write("half")
        raise KeyboardInterrupt

    try:
        _replace_into(str(path), write)
    except KeyboardInterrupt:
        pass
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == [
        "summary.md"]
    _replace_into(str(path), lambda tmp: open(tmp, "w").write("new\n"))
    assert path.read_text() == "new\n"


def test_cuda_without_a_cuda_device_is_refused_before_anything_starts(tmp_path, capsys):
    import pytest
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(dict(TINY, runtime={"threads": 1, "device": "cuda"})))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2   # was an AssertionError traceback
    err = capsys.readouterr().err.strip()
    assert err == ("mcengine: error: runtime.device: expected a device torch can use here "
                   "(torch finds no CUDA device), got 'cuda'")
    assert not out.exists()


def _tiny(tmp_path, **changes):
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump({**TINY, **changes}))
    return path


def test_a_bad_set_names_the_option_and_the_key_not_the_file(tmp_path, capsys):
    path = _tiny(tmp_path)
    for item, tail in [("a.b.c.d.e=1", "a: unknown key; valid keys: analysis"),
                       ("system.n=abc", "system.n: expected an integer"),
                       ("predictors.0.train=-1", "predictors[0].train: expected a positive"),
                       ("atmosphere.L0=[24, -1]", "atmosphere.L0[1]: expected a positive")]:
        assert main(["validate", str(path), "--set", item]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(
            f"mcengine: error: --set {item}: {tail}"), err
    # an error of the file itself is still the file's, whatever else --set changed
    bad = _tiny(tmp_path, system={"n": 8, "noise_ratio": 0.02, "nn": 3})
    assert main(["validate", str(bad), "--set", "system.n=9"]) == 2
    assert capsys.readouterr().err.startswith("mcengine: error: exp.yaml: system.nn: unknown")


def test_with_progress_on_a_refused_run_is_still_one_line(tmp_path, capsys):
    path = _tiny(tmp_path)
    file = tmp_path / "a-file"
    file.write_text("x")
    assert main(["run", str(path), "--out", str(file), "--set", "runtime.progress=true"]) == 2
    err = capsys.readouterr().err
    assert err == f"mcengine: error: --out: expected a folder, got the file '{file}'\n"
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--set", "runtime.progress=true"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("mcengine: estimated peak memory ~"), err    # still said when it runs
    # the same folder for another configuration: refused, one line, with progress on
    assert main(["run", str(path), "--out", str(out), "--set", "runtime.progress=true",
                 "--set", "ensemble.seed=2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a run of a different configuration" in err, err
