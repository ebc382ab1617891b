"""`cablecell sweep` as whole processes: against a Dask scheduler and workers started with Dask's own
CLIs (`dask scheduler`, `dask worker`, on loopback, outside the project directory) it writes the rows
a local `--jobs 2` sweep writes, and those equal single `cablecell run`s; the exit statuses."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
AXES = ["payload.mass=12,16", "payload.x0=-0.32,-0.30"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def _cablecell(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "plc", *args], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _dask(*args: str, cwd: Path, log: Path) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("dask")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]  # the same CLI
    return subprocess.Popen([*cmd, *args], cwd=cwd, env=_env(), stdout=log.open("w"), stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=60)


@pytest.mark.slow
def test_a_sweep_on_dask_cli_workers_writes_the_rows_of_a_local_sweep_and_of_single_runs(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    local = _cablecell("sweep", *AXES, "--controller", "swing", "--jobs", "2", "--quiet",
                       "--out", str(tmp_path / "local"), cwd=outside)
    assert local.returncode == 0, local.stderr
    expected = _rows(tmp_path / "local" / "sweep.csv")

    sched_file = tmp_path / "scheduler.json"
    scheduler = _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                      str(sched_file), cwd=outside, log=tmp_path / "scheduler.log")
    worker = None
    try:
        wait_for(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 120, "the scheduler file")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _dask("worker", address, "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                       cwd=outside, log=tmp_path / "worker.log")
        on_dask = _cablecell("sweep", *AXES, "--controller", "swing", "--dask", address, "--quiet",
                             "--out", str(tmp_path / "dask"), cwd=outside)
        assert on_dask.returncode == 0, on_dask.stderr + (tmp_path / "worker.log").read_text()[-3000:]
    finally:
        if worker is not None:
            _stop(worker)
        _stop(scheduler)
    assert _rows(tmp_path / "dask" / "sweep.csv") == expected
    assert json.loads((tmp_path / "dask" / "sweep.json").read_text())["executor"]["kind"] == "dask"

    for row in expected:  # and each row is what `cablecell run` writes for its point
        out = tmp_path / f"run-{row['payload.mass']}{row['payload.x0']}"
        run = _cablecell("run", "--set", f"payload.mass={row['payload.mass']}",
                         "--set", f"payload.x0={row['payload.x0']}", "--quiet", "--out", str(out), cwd=outside)
        assert run.returncode == 0, run.stderr
        e = json.loads((out / "summary.json").read_text())["energy_J"]
        got = {k: float(row[k]) for k in ("energy_motors_J", "energy_brakes_J", "energy_total_J", "energy_supply_J")}
        assert got == {"energy_motors_J": e["motors_total"], "energy_brakes_J": e["brakes_total"],
                       "energy_total_J": e["total"], "energy_supply_J": e["supply_total"]}


def test_an_unreachable_scheduler_exits_1_and_writes_nothing(tmp_path):
    out = tmp_path / "sweep"
    proc = _cablecell("sweep", "payload.mass=12,16", "--dask", "tcp://127.0.0.1:9", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 1
    assert "cannot reach the Dask scheduler" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("axis", ["payload.nope=1", "payload.mass=abc", "payload.mass=10:20:0"])
def test_bad_arguments_exit_2(tmp_path, axis):
    proc = _cablecell("sweep", axis, "--out", str(tmp_path / "sweep"), cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("cablecell: sweep: payload.")
    assert not (tmp_path / "sweep").exists()


def test_jobs_and_dask_are_exclusive(tmp_path):
    proc = _cablecell("sweep", "payload.mass=12", "--jobs", "2", "--dask", "tcp://127.0.0.1:9", cwd=tmp_path)
    assert proc.returncode == 2 and "not allowed with" in proc.stderr
