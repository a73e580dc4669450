"""Issue 10: a flight of hours with bounded memory in the ground station. The recorder (the
client's batch receive path, the .tlog, the collector, the resampled log, the summary) fed a
synthetic flight over loopback as fast as it takes it: its peak Python allocation for a stream
ten times longer stays where it was."""

from __future__ import annotations

import math
import socket
import time
import tracemalloc
from pathlib import Path

import pytest

import gcs.flightlog as flightlog
import gcs.telemetry_log as telemetry_log
from gcs.client import GcsClient
from gcs.flightlog import observer_vs_truth, summarize
from gcs.telemetry_log import RowLog, TelemetryCollector
from gcs.tlog import TlogWriter
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec

RATE_HZ = 250
BURST = 200  # datagrams sent before the client drains them (well inside its socket buffer)
CHUNK = 512  # rows: the collector's chunk in memory, the resampling's and the summary's chunk


def _frames(k: int, ap: MavCodec, sim: MavCodec) -> tuple[bytes, bytes]:
    t_us = 1_000_000 + k * 1_000_000 // RATE_HZ
    x = 0.001 * k
    control = ap.pack(mav.MAVLink_eulerfl_control_message, t_us, [x, 0.0, -1.0], 0.0,
                      [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [19.6, 0.0, 0.0, 0.0], [x, 0.0, -1.0])
    odo = sim.encode(sim.mav.odometry_encode(
        t_us, 1, 1, x + 1e-4, 0.0, -1.0, [1.0, 0.0, 0.0, 0.0], 0.25, 0.0, 0.0, 0.0, 0.0, 0.0,
        [math.nan] * 21, [math.nan] * 21))
    return control, odo


def _record(ticks: int, tmp: Path) -> tuple[int, int]:
    """Fly ``ticks`` control ticks of telemetry through a client; (peak traced bytes, rows)."""
    inst = ports.find_free_instance(start=700)
    ap, sim = MavCodec(1, 1), MavCodec(1, 25)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    col = TelemetryCollector()
    for name in ("control", "odometry"):  # rows beyond a small chunk wait on disk
        setattr(col, name, RowLog(getattr(col, name).width, chunk_rows=CHUNK))
    tracemalloc.start()
    tracemalloc.reset_peak()
    try:
        with TlogWriter(tmp / f"{ticks}.tlog") as tlog, \
                GcsClient(inst, tlog=tlog, heartbeat_period_s=math.inf) as client:
            client.batch_listeners.append(col.add_batch)
            api = (ports.LOCALHOST, ports.api_remote_port(inst))
            truth = (ports.LOCALHOST, ports.truth_port(inst))
            sent = 0
            for k in range(ticks):
                control, odo = _frames(k, ap, sim)
                tx.sendto(control, api)
                tx.sendto(odo, truth)
                sent += 2
                if sent % BURST == 0 or k == ticks - 1:
                    deadline = time.monotonic() + 30.0  # liveness only: nothing is lost
                    while client.rx_messages < sent and time.monotonic() < deadline:
                        client.poll(0.01)
            assert client.rx_messages == sent
        duration = (ticks - 1) / RATE_HZ
        log = col.to_flightlog(1.0, duration, float(RATE_HZ), 100.0, directory=tmp / str(ticks))
        summary = summarize(log, scenario="synthetic", mode="test", control_rate_hz=RATE_HZ,
                            wall_time_s=1.0)
        obs = observer_vs_truth(log)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        tx.close()
        col.close()
    assert summary["errors"]["x"]["rms"] == pytest.approx(1e-4, abs=1e-6)
    assert obs["x"]["final"] == pytest.approx(-1e-4, abs=1e-6)  # float32 on the wire
    assert log["v_true_ned"][:, 0] == pytest.approx(0.25)
    return peak, log.n


def test_recorder_memory_does_not_grow_with_the_flight(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    # small chunks, so that the short flight already spans many: what is left to grow is
    # whatever the recorder keeps per row
    monkeypatch.setattr(flightlog, "CHUNK_ROWS", CHUNK)
    monkeypatch.setattr(telemetry_log, "CHUNK_ROWS", CHUNK)
    _record(600, tmp_path)  # first use: imports, kernels loaded, caches filled
    short, rows_short = _record(2_500, tmp_path)
    long, rows_long = _record(25_000, tmp_path)
    assert rows_long > 9 * rows_short
    # 10x the stream: the whole-flight tables of the control and truth streams alone would
    # add 5 MB, the resampled log in memory 3.5 MB more
    assert long < short + 1_500_000, (short, long)
