"""CLI edges found in review: each bad input is one clear line and the right exit status."""

from __future__ import annotations

import json

import pytest

from plc.app.cli import main


@pytest.mark.parametrize("override,key", [
    ("task.target_x=0.25", "task.target_x"),  # not where the box touches the neighbour
    ("payload.x0=0.0", "payload.x0"),  # the start box would sit inside the placed box
])
def test_impossible_scenarios_are_config_errors(override, key, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--set", override, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"config error: {key}:" in err[0]
    assert not out.exists()


def test_a_directory_as_config_file_is_a_config_error(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path), "--quiet"]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_an_io_fault_on_the_fmu_target_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--inject", "stale_can:left@3", "--out", str(out), "--quiet"]) == 2
    assert "not of the fmu target" in capsys.readouterr().err
    assert not (out / "trace.csv").exists()


def test_fault_kind_names_the_injection_and_detected_as_the_monitor(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--inject", "camera_dropout@6.0+0.5", "--out", str(out), "--quiet"]) == 3
    f = json.loads((out / "summary.json").read_text())["fault"]
    assert (f["kind"], f["detected_as"], f["code"]) == ("camera_dropout", "camera_stale", 3)
    assert f["safe_state"] is True and f["brakes_confirmed"] is True


def test_build_fmu_into_a_directory(tmp_path, capsys):
    assert main(["build-fmu", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "CableRobotPlant.fmu").stat().st_size > 10_000
    assert not list(tmp_path.glob("*.tmp"))


def test_ptp_on_a_cell_too_weak_for_the_payload_is_refused_in_one_line(tmp_path, capsys):
    """A top drive too weak for 30 kg: the cell's rating refuses the task before anything runs (the
    swing reference, which could not complete, is never started)."""
    rc = main(["run", "--controller", "ptp", "--set", "payload.mass=30", "--set", "motors.top.current_max_A=0.25",
               "--set", "motors.top.current_continuous_A=0.2", "--out", str(tmp_path / "p"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "infeasible task" in err[0] and "top drive" in err[0]
    assert not (tmp_path / "p" / "trace.csv").exists()


def test_ctrl_c_in_a_run_is_one_line_exit_130_and_leaves_the_trace(tmp_path):
    """Ctrl-C reaches the terminal's whole process group (the run and its plot process): one line, exit
    130, no traceback, nothing left running, and trace.csv holds the scans made before it. The run is
    held in a 3 s blocked scan at t = 1 s, so the signal lands mid-run on a machine of any speed (in the
    lift, after the first scans' deferred imports: a KeyboardInterrupt inside an import's lock callback is printed
    by Python as "Exception ignored", which this test would take for a traceback)."""
    import os
    import signal
    import subprocess
    import sys

    from waiting import wait_until

    from plc.record.trace import read_trace

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "plc", "run", "--out", str(out), "--inject", "blocked_scan@1+3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            start_new_session=True)
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # in a log, one progress line per state; the block starts at 1 s, in the lift
            assert line.startswith("[swing/fmu] t="), line
            if " LIFT " in line:
                break
        os.killpg(proc.pid, signal.SIGINT)
        rest = proc.stderr.read()
        assert proc.wait(60) == 130
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lines = [line for line in rest.splitlines() if line]
    assert lines[-1] == "cablecell run: interrupted" and "Traceback" not in rest, rest

    def group_gone() -> bool:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        return False

    # nothing of the group is left: the plot process, and multiprocessing's resource tracker, which
    # exits on its own once the run's process is gone
    assert wait_until(group_gone, interval_s=0.01)
    trace = read_trace(out / "trace.csv")
    assert 0 < trace.scans < 12750 and trace.data["t"][-1] < 5.0


def test_a_run_process_ends_without_the_interpreters_teardown_and_its_output_whole(tmp_path):
    """`cablecell run` (argv from the command line) exits at once when done: no atexit handler runs
    (the interpreter's teardown, 0.1-0.15 s of freeing a run's memory, is skipped), and nothing it
    printed or wrote is lost. A caller's main([...]) returns as before (every other test)."""
    import os
    import subprocess
    import sys

    site, mark, out = tmp_path / "site", tmp_path / "teardown-ran", tmp_path / "run"
    site.mkdir()
    handler = f"atexit.register(lambda: open({str(mark)!r}, 'w').close())"
    (site / "sitecustomize.py").write_text(f"import atexit\n{handler}\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)}
    done = subprocess.run([sys.executable, "-m", "plc", "run", "--out", str(out)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines()[-1] == f"run directory: {out}"  # flushed before the exit
    assert "energy:" in done.stdout
    assert json.loads((out / "summary.json").read_text())["completed"] is True
    assert {"trace.csv", "report.md", "trajectory.png", "energy.png", "brakes.png"} <= {p.name for p in out.iterdir()}
    assert not mark.exists()
    # the same interpreter with the same sitecustomize does run atexit handlers otherwise
    subprocess.run([sys.executable, "-c", "pass"], env=env, check=True, timeout=120)
    assert mark.exists()
