"""The command line explains itself and refuses bad values: every verb has a description, every option a
help text, --help the exit codes and an example; every bad value of an option is one line on stderr and
exit status 2, before anything runs (nothing is written)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from plc.app.cli import _parser, main

REPO = Path(__file__).resolve().parents[2]


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("verb", sorted(_subparsers()))
def test_every_verb_explains_itself(verb):
    p = _subparsers()[verb]
    assert p.description and len(p.description) > 40
    assert "exit status:" in (p.epilog or "") and "example: cablecell " + verb in (p.epilog or "")
    for action in p._actions:
        if action.dest != "help":
            assert action.help, f"{verb}: {action.option_strings or action.dest} has no help text"


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("cablecell ")


@pytest.fixture
def places(tmp_path):
    """Bad places to write: a file where a directory should be, a path under a file, /proc."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    (tmp_path / "run").mkdir()
    return {"FILE": str(a_file), "UNDER_FILE": str(a_file / "sub"), "PROC": "/proc/cablecell-test/out",
            "OUT": str(tmp_path / "out"), "MISSING": str(tmp_path / "missing"), "RUN": str(tmp_path / "run")}


BAD_VALUES: list[tuple[list[str], str]] = [
    # compare --sweep-masses: each mass as payload.mass accepts it
    (["compare", "--sweep-masses", "abc", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--sweep-masses", "-5", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--sweep-masses", "nan", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--sweep-masses", "inf", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--sweep-masses", "1e9", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--sweep-masses", "10,0", "--out", "OUT"], "--sweep-masses"),
    (["compare", "--out", ""], "--out"),
    (["compare", "--out", "FILE"], "--out"),
    # run
    (["run", "--out", ""], "--out"),
    (["run", "--out", "FILE"], "--out"),
    (["run", "--out", "UNDER_FILE"], "--out"),
    (["run", "--out", "PROC"], "--out"),
    (["run", "--controller", "fast", "--out", "OUT"], "--controller"),
    (["run", "--target", "plc", "--out", "OUT"], "--target"),
    (["run", "--inject", "explosion@3", "--out", "OUT"], "--inject"),
    (["run", "--inject", "camera_dropout@soon", "--out", "OUT"], "--inject"),
    (["run", "--inject", "drive_fault@3", "--out", "OUT"], "--inject"),
    (["run", "--can-log", "can.foo", "--out", "OUT"], "--can-log"),
    (["run", "--can-log", "", "--out", "OUT"], "--can-log"),
    (["run", "--can-log", "MISSING/can.asc", "--out", "OUT"], "--can-log"),
    (["run", "--quiet=yes", "--out", "OUT"], "--quiet"),
    (["run", "--nosuch", "--out", "OUT"], "--nosuch"),
    # serve (nothing starts: the values are refused while parsing)
    (["serve", "--pace", "0"], "--pace"),
    (["serve", "--pace", "-2"], "--pace"),
    (["serve", "--pace", "nan"], "--pace"),
    (["serve", "--pace", "inf"], "--pace"),
    (["serve", "--pace", "fast"], "--pace"),
    (["serve", "--max-cycles", "-1"], "--max-cycles"),
    (["serve", "--max-cycles", "2.5"], "--max-cycles"),
    (["serve", "--state-dir", "FILE"], "--state-dir"),
    (["serve", "--state-dir", ""], "--state-dir"),
    (["serve", "--inject", "x@y"], "--inject"),
    # build-fmu
    (["build-fmu", "--out", ""], "--out"),
    (["build-fmu", "--out", "UNDER_FILE/plant.fmu"], "--out"),
    (["build-fmu", "--out", "PROC"], "--out"),
    # report, export, replay: the run directory
    (["report", "MISSING"], "RUN_DIR"),
    (["report", ""], "RUN_DIR"),
    (["replay", "MISSING"], "RUN_DIR"),
    (["replay", "RUN", "--out", ""], "--out"),
    (["replay", "RUN", "--out", "FILE"], "--out"),
    (["export", "RUN", "--format", "csv"], "--format"),
    (["nosuchverb"], "nosuchverb"),
]


@pytest.mark.parametrize("argv,option", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_a_bad_value_is_one_line_and_exit_2(argv, option, places, capsys):
    argv = [places[a.split("/")[0]] + a[len(a.split("/")[0]):] if a.split("/")[0] in places else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("cablecell") and "error:" in err[0] and option in err[0], err[0]
    if argv[0] in ("run", "compare"):
        assert not Path(places["OUT"]).exists(), "something ran before the bad value was refused"


def test_a_bad_value_in_a_process_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "plc", "compare", "--sweep-masses", "abc", "--out", str(tmp_path / "c")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1
    assert p.stderr.startswith("cablecell compare: error: argument --sweep-masses: 'abc' is not a number")
    assert not (tmp_path / "c").exists()
