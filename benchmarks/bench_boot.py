"""How soon a starting autopilot talks, how soon it answers, and the longest silence between.

Starts ``python -m autopilot`` (no simulator) and prints, for each start, the wall time from
the spawn to its first HEARTBEAT (the boot announcer's, MAV_STATE_BOOT), to its first
heartbeat with a mode (the loop runs and answers), the number of heartbeats and the longest
gap between two of them meanwhile (the handover from the announcer to the loop included); at
the end the largest gap on each cache. By default each checkout starts once on a cold numba
cache (a fresh ``NUMBA_CACHE_DIR``: every kernel compiles, minutes) and then ``--repeats``
times on the cache that start filled (warm).

    python benchmarks/bench_boot.py [--repeats 2] [--warm-only] [--first-only] [--against DIR]

``--warm-only`` skips the cold start (the checkout's own cache); ``--first-only`` stops each
start at its first HEARTBEAT; ``--against DIR`` runs the same for another checkout's
autopilot first (a clone of main: before and after in one run). A start whose process exits
before its loop is up ends the benchmark with its exit code and its last line on stderr.

``--make-demo``: a new user's first ``make demo`` instead. A scratch ``git clone`` of this
repository's committed HEAD (no ``.venv``, no numba cache: every ``*.nbi``/``*.nbc`` removed),
``make demo`` run in a pseudo-terminal as a person's shell runs it; prints the wall time from
``make demo`` to the start of ``gcs demo`` (the venv install), to the autopilot's first
HEARTBEAT (the boot announcer's, from the demo's .tlog), to its first heartbeat with a mode
(its loop runs), to the end, and what the terminal showed meanwhile: each line as it
appeared (redraws of a live line that differ only in their numbers folded into one, with
the times of the first and the last).

    python benchmarks/bench_boot.py --make-demo [--keep]
"""

from __future__ import annotations

import argparse
import os
import pty
import re
import select
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, NamedTuple

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols import ports  # noqa: E402
from protocols.mavlink import MavCodec  # noqa: E402

CUSTOM_MODE_ENABLED = 1
START_LIMIT_S = 3600.0  # a cold start's compile on a loaded machine: minutes


class BootGap(NamedTuple):
    first_s: float  # spawn to the first HEARTBEAT
    up_s: float | None  # spawn to the first heartbeat with a mode (None: not waited for)
    gap_s: float  # the longest time between two heartbeats
    beats: int  # heartbeats heard


def one_start(instance: int, env: dict[str, str], first_only: bool = False,
              cwd: Path = ROOT) -> BootGap:
    with tempfile.TemporaryFile() as err:
        return _one_start(instance, env, first_only, cwd, err)


def _one_start(instance: int, env: dict[str, str], first_only: bool, cwd: Path,
               err: IO[bytes]) -> BootGap:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind((ports.LOCALHOST, ports.gcs_remote_port(instance)))
    rx.settimeout(1.0)
    codec = MavCodec(255, 190)
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "autopilot", "--instance", str(instance)],
                         cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=err)
    first = up = None
    last = t0
    gap = 0.0
    beats = 0
    try:
        while up is None:
            try:
                data = rx.recv(4096)
            except TimeoutError:
                if p.poll() is not None:
                    err.seek(0)
                    lines = err.read().decode(errors="replace").strip().splitlines()
                    raise SystemExit(f"the autopilot in {cwd} exited with code {p.returncode}"
                                     f" while booting: {lines[-1] if lines else '(no stderr)'}"
                                     ) from None
                if time.monotonic() - t0 > START_LIMIT_S:
                    raise SystemExit(f"the autopilot in {cwd} did not start its loop within "
                                     f"{START_LIMIT_S:g} s") from None
                continue
            now = time.monotonic()
            for m in codec.parse(data):
                if m.get_type() != "HEARTBEAT":
                    continue
                beats += 1
                if first is None:
                    first = now - t0
                    if first_only:
                        return BootGap(first, None, 0.0, 1)
                else:
                    gap = max(gap, now - last)
                last = now
                if m.base_mode & CUSTOM_MODE_ENABLED:
                    up = now - t0
    finally:
        if p.poll() is None:
            p.terminate()
        p.wait()
        rx.close()
    assert first is not None
    return BootGap(first, up, gap, beats)


ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][A-Za-z0-9]")


def _screen_lines(chunks: list[tuple[float, bytes]]) -> list[tuple[float, float, str]]:
    """(first seen s, last seen s, text) of each line the terminal showed, in order; lines
    that differ only in digits and spinner glyphs (a live line's redraws) folded together."""
    out: list[tuple[float, float, str]] = []
    keys: list[str] = []
    buf = ""
    for t, data in chunks:
        buf += data.decode("utf-8", errors="replace")
        parts = re.split(r"[\r\n]|\x1b\[\d*A|\x1b\[2K", buf)
        buf = parts.pop()
        for raw in parts:
            text = ANSI.sub("", raw).strip()
            if not text:
                continue
            key = re.sub(r"[\d.]+|[\u2800-\u28ff]", "#", text)
            if keys and keys[-1] == key:
                out[-1] = (out[-1][0], t, text)
            else:
                keys.append(key)
                out.append((t, t, text))
    return out


def make_demo(keep: bool) -> None:
    """A fresh clone's first ``make demo`` (module doc, ``--make-demo``)."""
    from gcs.tlog import read_tlog

    scratch = Path(tempfile.mkdtemp(prefix="bench-boot-"))
    repo = scratch / "repo"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(repo)], check=True)
    for cached in [*repo.rglob("*.nbi"), *repo.rglob("*.nbc")]:
        cached.unlink()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    env.update(TERM="xterm-256color", COLUMNS="120", LINES="40")
    master, slave = pty.openpty()
    t0_wall, t0 = time.time(), time.monotonic()
    proc = subprocess.Popen(["make", "demo"], cwd=repo, env=env, stdin=slave, stdout=slave,
                         stderr=slave, close_fds=True)
    os.close(slave)
    chunks: list[tuple[float, bytes]] = []
    while True:
        r, _, _ = select.select([master], [], [], 1.0)
        if r:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the terminal's last writer is gone
                break
            if not data:
                break
            chunks.append((time.monotonic() - t0, data))
        elif proc.poll() is not None:
            break
    code = proc.wait()
    end = time.monotonic() - t0
    os.close(master)
    lines = _screen_lines(chunks)
    demo_start = next((a for a, _, text in lines if text.startswith("SITL instance")), None)
    first = up = None
    tlog = repo / "out" / "demo" / "flight.tlog"
    if tlog.is_file():
        for rec in read_tlog(tlog):
            m = rec.msg
            if rec.link != 0 or m.get_type() != "HEARTBEAT" or m.get_srcSystem() != 1:
                continue
            if first is None:
                first = rec.t_wall_s - t0_wall
            if m.base_mode & CUSTOM_MODE_ENABLED:
                up = rec.t_wall_s - t0_wall
                break

    def s(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f} s"

    print(f"fresh clone's first make demo ({os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.2f} at the end), exit code {code}")
    print(f"  gcs demo starts (venv installed): {s(demo_start)}")
    print(f"  first HEARTBEAT (MAV_STATE_BOOT):  {s(first)}")
    print(f"  loop up (heartbeat with a mode):   {s(up)}")
    print(f"  make demo done:                    {s(end)}")
    print("what the terminal showed (first s - last s: line):")
    for a, b, text in lines:
        print(f"  {a:7.1f} - {b:7.1f}: {text[:150]}")
    if keep:
        print(f"kept {scratch}")
    else:
        shutil.rmtree(scratch, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="warm starts per checkout")
    ap.add_argument("--warm-only", action="store_true",
                    help="no cold start: the checkout's own numba cache")
    ap.add_argument("--make-demo", action="store_true",
                    help="a fresh clone's first make demo instead (see the module doc)")
    ap.add_argument("--keep", action="store_true", help="--make-demo: keep the scratch clone")
    ap.add_argument("--first-only", action="store_true",
                    help="stop each start at its first HEARTBEAT (the loop's time not measured)")
    ap.add_argument("--against", type=Path, default=None, metavar="CHECKOUT",
                    help="the same for CHECKOUT's autopilot first (another checkout, e.g. a "
                         "clone of main: before/after in one run)")
    args = ap.parse_args()
    if args.make_demo:
        make_demo(args.keep)
        return
    n = ports.find_free_instance(700)
    print(f"autopilot start, instance {n}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.2f}")
    print("  cache | first HEARTBEAT s | loop up s | heartbeats | longest heartbeat gap s")
    trees = [ROOT] if args.against is None else [args.against.resolve(), ROOT]
    for tree in trees:
        largest: dict[str, float] = {}
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ)
            runs = ["warm"] * args.repeats
            if not args.warm_only:
                env["NUMBA_CACHE_DIR"] = cache  # (empty: the first start compiles into it)
                runs.insert(0, "cold")
            for which in runs:
                r = one_start(n, env, args.first_only, tree)
                largest[which] = max(largest.get(which, 0.0), r.gap_s)
                loop = "-" if r.up_s is None else f"{r.up_s:.2f}"
                print(f"  {which:5s} | {r.first_s:17.2f} | {loop:>9s} | {r.beats:10d} | "
                      f"{r.gap_s:.2f}  {tree}", flush=True)
        print(f"largest heartbeat gap in {tree}: "
              + ", ".join(f"{k} cache {v:.2f} s" for k, v in largest.items()), flush=True)


if __name__ == "__main__":
    main()
