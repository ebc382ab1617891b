"""The scan's hot path compiled to C with mypyc, measured against the interpreted checkout
(issue 18, goal 1: is compiling the program the way to 100x real time?).

Copies this checkout's plc, fmu, hw and config into a temporary directory, compiles the modules of the
scan's hot path there with mypyc (it ships with mypy, a test extra; gcc and setuptools needed),
then runs the default swing and PTP cycles with each tree in interleaved child processes:
the traces must be the same bytes, and it prints the scan loop's real-time factor and the
program's per-scan p50 for both, with their ratio, beside the goals. The checkout itself is not
touched: a compiled module beside its source would shadow every later edit of that source.
Run: python benchmarks/bench_native.py [PAIRS]   (about 1 min to compile, 20 s per pair)
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# what every scan runs: the program (estimator, monitors, FSM, the methods' specs), the control maths,
# the energy meter and the runtime's loop; FmuTarget stays interpreted (its cost is the ctypes calls)
HOT_MODULES = (
    "plc/program/estimator.py", "plc/program/frame.py", "plc/program/monitors.py", "plc/program/fsm.py",
    "plc/program/spec.py", "plc/program/brakes.py", "plc/methods/swing.py", "plc/methods/ptp.py",
    "plc/methods/lift.py", "plc/control/cartesian.py", "plc/control/commands.py", "plc/control/kinematics.py",
    "plc/control/profiles.py", "plc/control/rating.py", "plc/control/feasibility.py", "plc/core/iec.py",
    "plc/record/energy.py", "plc/runtime/scan.py",
)
SETUP = textwrap.dedent("""\
    import sys
    from mypyc.build import mypycify
    from setuptools import setup
    setup(name="cablecell-native-bench", py_modules=[], packages=[], ext_modules=mypycify(sys.argv.pop(1).split(",")))
    """)


def build(tree: Path) -> None:
    """A copy of the checkout's packages in `tree`, the hot modules compiled in place."""
    skip = shutil.ignore_patterns("__pycache__", "*.so", "*.pyc")
    for package in ("plc", "fmu", "hw", "config"):
        shutil.copytree(ROOT / package, tree / package, ignore=skip)
    (tree / "setup_native.py").write_text(SETUP)
    print(f"compiling {len(HOT_MODULES)} modules with mypyc ...", flush=True)
    done = subprocess.run([sys.executable, "setup_native.py", ",".join(HOT_MODULES), "build_ext", "--inplace"],
                          cwd=tree, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit("mypyc build failed:\n" + "\n".join((done.stdout + done.stderr).splitlines()[-20:]))
    missing = [m for m in HOT_MODULES if not list((tree / m).parent.glob(Path(m).stem + ".*.so"))]
    if missing:
        sys.exit(f"mypyc built no extension for {missing}")


def measure() -> None:
    """Child: one swing and one PTP cycle to run directories (their traces hashed), then the swing's
    scan loop three times; prints one JSON line."""
    import plc.program.estimator
    from plc.app.run import run_cycle
    from plc.config.schema import load_config

    cfg = load_config()
    hashes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for controller in ("swing", "ptp"):
            run_cycle(cfg, controller, out_dir=Path(tmp) / controller)
            hashes[controller] = hashlib.sha256((Path(tmp) / controller / "trace.csv").read_bytes()).hexdigest()
    rtf, p50 = [], []
    for _ in range(3):
        s = run_cycle(cfg).summary
        rtf.append(s["sim_time_s"] / s["wall_time_s"])
        p50.append(s["scan"]["exec_us_p50"])
    print(json.dumps({"compiled": plc.program.estimator.__file__.endswith(".so"), "hashes": hashes,
                      "rtf": statistics.median(rtf), "program_us_p50": statistics.median(p50)}))


def run_child(tree: Path, cwd: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--measure"], env=env, cwd=cwd,
                          capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"the measurement with {tree} failed:\n" + "\n".join(done.stderr.splitlines()[-15:]))
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(pairs: int) -> None:
    with tempfile.TemporaryDirectory(prefix="cablecell-native-") as tmp:
        tree = Path(tmp) / "tree"
        build(tree)
        results: dict[str, list[dict]] = {"interpreted": [], "compiled": []}
        for i in range(pairs):  # interleaved: the VM's speed drifts by more than the pairs differ
            for name, path in (("interpreted", ROOT), ("compiled", tree)):
                results[name].append(run_child(path, Path(tmp)))
            print(f"pair {i + 1}/{pairs}: " + ", ".join(
                f"{name} {r[-1]['rtf']:.1f}x {r[-1]['program_us_p50']:.1f} us" for name, r in results.items()),
                flush=True)
    plain, native = results["interpreted"], results["compiled"]
    if not all(r["compiled"] for r in native) or any(r["compiled"] for r in plain):
        sys.exit("a child imported the wrong tree (PYTHONPATH shadowed?)")
    same = all(r["hashes"] == plain[0]["hashes"] for r in plain + native)
    print(f"traces (swing, PTP) the same bytes interpreted and compiled: {'yes' if same else 'NO'} "
          f"(swing {plain[0]['hashes']['swing'][:8]}…, PTP {plain[0]['hashes']['ptp'][:8]}…)")
    for key, label, unit, target, better in (("rtf", "scan loop real-time factor", "x", 100, "high"),
                                             ("program_us_p50", "program per scan p50", " us", 5, "low")):
        a = statistics.median(r[key] for r in plain)
        b = statistics.median(r[key] for r in native)
        ratio = b / a if better == "high" else a / b
        met = b >= target if better == "high" else b <= target
        print(f"{label}: interpreted {a:.1f}{unit}, compiled {b:.1f}{unit} (median of {pairs}; compiled "
              f"{ratio:.2f}x better) [goal {'≥' if better == 'high' else '≤'} {target}{unit}: "
              f"{'met' if met else 'not met'}]")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    if sys.argv[1:] == ["--measure"]:
        measure()
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
