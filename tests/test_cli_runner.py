"""`mcengine run` / `mcengine report`: bad input exits 2 with one line and leaves no folder;
a smoke run writes a dataset, figures and a summary; report rebuilds them."""
import os

import pytest

from mcengine.cli import main

GOOD = """\
name: cli
system: {n: 8, delay: 2}
atmosphere: {L0: 24.0}
wind: {model: constant, speed: 10.0, duration: 0.05}
ensemble: {realisations: 2, seed: 1}
predictors:
  - {name: classical, kind: classical, spatial: 1, temporal: 1, train: 0.01}
  - {name: forgetting, kind: rls, spatial: 3, temporal: 2, forgetting: 0.99}
# the RLS start-up (0.25 s) is longer than this run: the window is chosen, not the default
analysis: {window: [0.01, 0.05]}
runtime: {threads: 1, progress: false}
"""

BAD = {
    "yaml_syntax": (GOOD.replace("{n: 8, delay: 2}", "{n: 8, delay: 2"), "invalid YAML"),
    "unknown_key": (GOOD.replace("delay: 2", "dealy: 2"), "did you mean 'delay'"),
    "wrong_type": (GOOD.replace("L0: 24.0", "L0: eighty"), "atmosphere.L0"),
    "out_of_range": (GOOD.replace("forgetting: 0.99", "forgetting: 1.5"),
                     "predictors[1].forgetting"),
    "empty_predictors": (GOOD.split("predictors:")[0] + "predictors: []\nruntime: {threads: 1}\n",
                         "non-empty list of predictors"),
    "unknown_kind": (GOOD.replace("kind: rls", "kind: kalman"), "predictors[1].kind"),
    "delay_below_1": (GOOD.replace("delay: 2", "delay: 0"), "system.delay"),
    "duplicate_names": (GOOD.replace("name: forgetting", "name: classical"),
                        "not used by another predictor"),
    "missing_measured_file": (GOOD.replace("{model: constant, speed: 10.0, duration: 0.05}",
                                           "{model: measured, file: /nonexistent/wind.csv}"),
                              "wind.file"),
    "probe_outside_grid": (GOOD + "outputs: {probes: [[8, 1]]}\n", "outputs.probes[0]"),
    "unknown_reference": (GOOD + "analysis: {reference: nobody}\n", "analysis.reference"),
    "even_spatial_order": (GOOD.replace("spatial: 3", "spatial: 2"), "odd spatial order"),
}


def _run(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_line_and_no_folder(case, tmp_path, capsys):
    text, needle = BAD[case]
    f = tmp_path / "exp.yaml"
    f.write_text(text)
    out = tmp_path / "out"
    rc, err = _run(["run", str(f), "--out", str(out)], capsys)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcengine: error: "), err
    assert needle in lines[0], lines[0]
    assert not out.exists()


def test_compiled_kernel_without_a_compiler_exits_2_with_one_line(tmp_path, capsys,
                                                                   monkeypatch):
    from mcengine.predictors import ckernel

    monkeypatch.setenv("MCENGINE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(ckernel, "_CACHE", {})
    monkeypatch.setattr(ckernel, "_COMPILER", [("/bin/false", "a compiler that always fails")])
    f = tmp_path / "exp.yaml"
    f.write_text(GOOD.replace("progress: false", "progress: false, kernel: compiled"))
    out = tmp_path / "out"
    for argv in (["validate", str(f)], ["run", str(f), "--out", str(out)]):
        rc, err = _run(argv, capsys)   # one line: no second, warning line
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, err
        assert lines[0].startswith("mcengine: error: runtime.kernel: expected a C compiler"), err
    assert not out.exists()


def test_unwritable_output_folder(tmp_path, capsys):
    f = tmp_path / "exp.yaml"
    f.write_text(GOOD)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc, err = _run(["run", str(f), "--out", str(blocker / "sub")], capsys)
    assert rc == 2 and err.count("\n") == 1 and "cannot write the output folder" in err
    assert blocker.read_text() == "not a folder"


def test_bad_set_override(tmp_path, capsys):
    f = tmp_path / "exp.yaml"
    f.write_text(GOOD)
    rc, err = _run(["run", str(f), "--set", "ensemble.realisations", "--out",
                    str(tmp_path / "o")], capsys)
    assert rc == 2 and "--set" in err and not (tmp_path / "o").exists()


def test_missing_file_and_bad_report(tmp_path, capsys):
    rc, err = _run(["run", str(tmp_path / "nope.yaml")], capsys)
    assert rc == 2 and "cannot read experiment file" in err
    rc, err = _run(["report", str(tmp_path / "nowhere")], capsys)
    assert rc == 2 and "no such folder" in err
    (tmp_path / "exp.yaml").write_text("name: x\n")         # exists, but is no dataset
    rc, err = _run(["report", str(tmp_path / "exp.yaml")], capsys)
    assert rc == 2 and "(not a .nc file)" in err
    (tmp_path / "empty").mkdir()
    rc, err = _run(["report", str(tmp_path / "empty")], capsys)
    assert rc == 2 and "found none" in err


@pytest.mark.slow
def test_run_then_report_then_refuse_changed_config(tmp_path, capsys):
    f = tmp_path / "exp.yaml"
    f.write_text(GOOD)
    out = tmp_path / "out"
    rc = main(["run", str(f), "--out", str(out)])
    assert rc == 0
    for name in ("cli.nc", "rms_time.png", "summary.md", "run.json", "config.yaml"):
        assert (out / name).exists(), name
    os.remove(out / "rms_time.png")
    os.remove(out / "summary.md")
    assert main(["report", str(out)]) == 0
    assert (out / "rms_time.png").exists() and (out / "summary.md").exists()
    capsys.readouterr()
    rc, err = _run(["run", str(f), "--out", str(out), "--set", "ensemble.seed=2"], capsys)
    assert rc == 2 and "different configuration (it differs at ensemble.seed)" in err
    assert (out / "cli.nc").exists()                  # the old run is untouched


def test_progress_bar_only_on_a_terminal(monkeypatch):
    import io
    import sys

    from mcengine.runs.run import _Progress

    class TTY(io.StringIO):
        def isatty(self):
            return True

    for stream, shown in ((TTY(), True), (io.StringIO(), False)):
        monkeypatch.setattr(sys, "stderr", stream)
        bar = _Progress(100, True, 2)
        for _ in range(4):
            bar(25)
        bar.close()
        text = stream.getvalue()
        assert ("100/100" in text and "frame" in text) is shown, text


def test_version_plain_help_and_one_line_warnings(capsys):
    import warnings

    from mcengine import __version__
    from mcengine.cli import _cli_warnings
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"mcengine {__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "``" not in capsys.readouterr().out             # no raw reStructuredText
    old = warnings.formatwarning
    with _cli_warnings():   # what warnings prints to stderr (pytest records them instead)
        text = warnings.formatwarning("mcengine: compiled kernel unavailable;\n  using torch",
                                      RuntimeWarning, "x.py", 1, "source line")
    assert text == "mcengine: warning: compiled kernel unavailable; using torch\n"
    assert warnings.formatwarning is old
