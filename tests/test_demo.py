"""Process management (no orphans, whatever the parent does) and the end-to-end demo."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from gcs.lab.processes import (
    ChildExitedError,
    ProcessGroup,
    autopilot_argv,
    cpu_layout,
    running_on,
    simulator_argv,
)
from gcs.lab.scenarios import FlightSpec

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]
REPO = Path(__file__).resolve().parents[1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purposes (its parent has not reaped it yet)
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _wait_dead(pids: list[int], timeout_s: float = 60.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive = [p for p in pids if _alive(p)]
        if not alive:
            return []
        time.sleep(0.02)
    return [p for p in pids if _alive(p)]


def test_stop_all_and_own_process_groups(tmp_path: Path) -> None:
    with ProcessGroup(tmp_path, grace_s=1.0) as g:
        a = g.start("a", SLEEPER)
        b = g.start("b", SLEEPER)
        pids = [a.proc.pid, b.proc.pid]
        for p in pids:
            assert os.getpgid(p) == p  # its own group, not ours: Ctrl-C does not reach it
        g.check()
    assert _wait_dead(pids) == []
    assert (tmp_path / "a.stderr").exists() and (tmp_path / "b.log").exists()


def test_cpu_layout_shares_one_cpu_for_the_pair_on_two_cpus_only() -> None:
    assert cpu_layout({0, 1}, 0, "auto") == ({0}, {1})
    assert cpu_layout({0, 1}, 3, "auto") == ({1}, {0})  # (parallel demos spread)
    assert cpu_layout({2, 5}, 1, "shared") == ({5}, {2})  # (the CPUs this process may use)
    assert cpu_layout({0, 1, 2, 3}, 0, "auto") is None  # (the pair spins on two, the rest)
    assert cpu_layout({0, 1, 2, 3}, 6, "shared") == ({2}, {0, 1, 3})
    assert cpu_layout({0}, 0, "shared") is None and cpu_layout({0, 1}, 0, "free") is None
    with pytest.raises(ValueError, match="cpu layout"):
        cpu_layout({0, 1}, 0, "pinned")


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and two CPUs")
def test_children_move_to_their_cpus_and_the_caller_gets_its_own_back(tmp_path: Path) -> None:
    mine = os.sched_getaffinity(0)
    first, *rest = sorted(mine)
    threads = [sys.executable, "-c", "import threading, time; [threading.Thread(target="
               "time.sleep, args=(60,), daemon=True).start() for _ in range(3)]; time.sleep(60)"]
    with running_on(frozenset(rest)):
        assert os.sched_getaffinity(0) == set(rest)
        with ProcessGroup(tmp_path, grace_s=1.0) as g:
            child = g.start("a", threads)
            task = Path(f"/proc/{child.proc.pid}/task")
            deadline = time.monotonic() + 60.0  # (its three threads started: a bound)
            while len(list(task.iterdir())) < 4 and time.monotonic() < deadline:
                time.sleep(0.01)
            g.move_to(frozenset({first}))
            tids = [int(t.name) for t in task.iterdir()]
            assert len(tids) == 4
            assert all(os.sched_getaffinity(t) == {first} for t in tids)
    assert os.sched_getaffinity(0) == mine


def test_crashed_child_is_reported_with_its_stderr(tmp_path: Path) -> None:
    crash = [sys.executable, "-c", "import sys; sys.stderr.write('boom: bad option\\n'); "
             "sys.exit(3)"]
    with ProcessGroup(tmp_path, grace_s=1.0) as g:
        s = g.start("sleeper", SLEEPER)
        g.start("crasher", crash)
        deadline = time.monotonic() + 60.0  # (ends at the report: bounds a failure only)
        with pytest.raises(ChildExitedError, match=r"crasher exited with code 3[\s\S]*boom"):
            while time.monotonic() < deadline:
                g.check()
                time.sleep(0.02)
    assert _wait_dead([s.proc.pid]) == []


_PARENT = textwrap.dedent("""
    import signal, sys, time
    # Ctrl-C as in a terminal: a shell without job control starts background jobs with SIGINT
    # ignored, and Python then keeps it ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path.insert(0, {repo!r})
    from gcs.lab.processes import ProcessGroup
    g = ProcessGroup({out!r}, grace_s=1.0)
    a = g.start("a", {sleeper!r})
    b = g.start("b", {sleeper!r})
    print(a.proc.pid, b.proc.pid, flush=True)
    {tail}
""")


@pytest.mark.parametrize("how", ["sigint", "sigterm", "sighup", "sigkill", "exception"])
def test_no_orphans_whatever_happens_to_the_parent(tmp_path: Path, how: str) -> None:
    # (the exception comes after a pause: the test first checks that the children run)
    tail = {"exception": "time.sleep(1.0); raise RuntimeError('the flight failed')"}.get(
        how, "time.sleep(60)")
    code = _PARENT.format(repo=str(REPO), out=str(tmp_path), sleeper=SLEEPER, tail=tail)
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        pids = [int(x) for x in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        sig = {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sighup": signal.SIGHUP,
               "sigkill": signal.SIGKILL}.get(how)
        if sig is not None:
            parent.send_signal(sig)
        parent.wait(timeout=60)  # (bounds a failure only: a loaded machine is slow)
        # SIGKILL: no Python runs in the parent; the kernel's PDEATHSIG stops the children
        assert _wait_dead(pids) == [], f"orphans left after {how}"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_scenario_reaches_both_processes() -> None:
    spec = FlightSpec(scenario="wind", wind_moment_frd_nm=(0.02, 0.03, 0.04), adaptive=True,
                      control_rate_hz=250.0, model_scale=0.8, sensors="realistic",
                      estimator="onboard", seed=7, ground=True)
    sim = simulator_argv(spec, 3, realtime=False)
    ap = autopilot_argv(spec, 3, realtime=True)
    assert sim[1:3] == ["-m", "simulator"] and ap[1:3] == ["-m", "autopilot"]
    assert "--wind-moment=0.02,0.03,0.04" in sim
    assert sim[sim.index("--imu-rate") + 1] == "250.0"
    assert sim[sim.index("--sensors") + 1] == "realistic" and "--ground" in sim
    assert sim[sim.index("--seed") + 1] == "7" and "--realtime" not in sim
    assert ap[ap.index("--model-scale") + 1] == "0.8" and "--adaptive" in ap
    assert ap[ap.index("--estimator") + 1] == "onboard" and "--realtime" in ap
    assert ap[ap.index("--rate") + 1] == "250.0"


def _missing_processes() -> list[str]:
    return [m for m in ("simulator", "autopilot")
            if importlib.util.find_spec(f"{m}.__main__") is None]


@pytest.mark.system
def test_demo_end_to_end(tmp_path: Path) -> None:
    missing = _missing_processes()
    if missing:
        pytest.skip(f"`python -m {' / '.join(missing)}` does not exist yet "
                    "(being written against docs/PROTOCOL.md)")
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "gcs", "demo", "--duration", "5", "--out",
                        str(out), "--no-figures"], capture_output=True, text=True, timeout=180,
                       cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "lockstep"
    assert summary["duration_s"] == pytest.approx(5.0, abs=0.02)
    assert not summary["crashed"] and summary["landed"]
    assert summary["late_start_s"] == 0.0
    assert summary["errors"]["z"]["rms"] < 0.5
    assert "observer_vs_truth" in summary and "x" in summary["observer_vs_truth"]
    assert (out / "flight.tlog").stat().st_size > 0 and (out / "flight.rrd").exists()
    if len(os.sched_getaffinity(0)) == 2:  # (--cpu-layout auto: the pair shares one CPU)
        lay = summary["cpu_layout"]
        assert len(lay["pair"]) == 1 and set(lay["pair"]) | set(lay["ground_station"]) == set(
            os.sched_getaffinity(0))
    # `report` rebuilds the same summary from the tlog alone
    r2 = subprocess.run([sys.executable, "-m", "gcs", "report", str(out / "flight.tlog"),
                         "--out", str(tmp_path / "rep"), "--no-figures", "--no-rrd"],
                        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r2.returncode == 0, r2.stdout + r2.stderr
    rep = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert rep["errors"] == summary["errors"]


def test_no_ground_puts_the_simulator_on_a_stand_until_lift_off() -> None:
    """--no-ground used to be refused (the vehicle free-fell while disarmed); the simulator now
    holds it on a stand until armed thrust lifts it (tests/test_sim_stand.py)."""
    sim = simulator_argv(FlightSpec(ground=False), 3, realtime=False)
    assert "--no-ground" in sim and sim[sim.index("--stand-release") + 1] == "liftoff"
    assert "--stand-release" not in simulator_argv(FlightSpec(ground=True), 3, realtime=False)
