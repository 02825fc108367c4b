"""A Dask cluster that is not there, not one, or goes away is the user's to act on: one line,
exit 2 (``ToolboxError``), within a stated time, never "a bug in the toolbox". Real
LocalClusters and small fake servers on the loopback address; every server here is bounded
and closed by its test."""

from __future__ import annotations

import http.server
import socket
import threading
import time

import pytest
from tests_helpers import ROOT

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.errors import ToolboxError
from toolbox.robust import sweep_design
from toolbox.robust.executors import DaskExecutor

ROBUST = ROOT / "designs" / "robust" / "ackermann_point_robust.toml"


@pytest.mark.parametrize("address", ["foo", "", "http://127.0.0.1:8786", "tcp://host"])
def test_a_malformed_address_is_one_line_and_exit_2(address, capsys):
    code = main(["sweep", str(ROBUST), "--samples", "10", "--scheduler", address, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--scheduler" in err, err


@pytest.fixture
def silent_port():
    """A port that accepts connections and never says a word."""
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join(2)
    for conn in held:
        conn.close()
    server.close()


@pytest.fixture
def web_server():
    """A web server where the scheduler should be."""
    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # the bad request it gets is expected
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.mark.parametrize("server", ["silent_port", "web_server"])
def test_no_scheduler_there_is_an_error_within_its_time(server, request):
    address = request.getfixturevalue(server)
    start = time.monotonic()
    with pytest.raises(ToolboxError, match="no dask scheduler answers there"):
        DaskExecutor(address, connect_s=1.0)
    assert time.monotonic() - start < 1.5 * 1.0 + 1.0 + 2.0  # the stated wait, and slack


def test_a_scheduler_without_workers_is_an_error_within_its_time():
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        start = time.monotonic()
        with pytest.raises(ToolboxError, match="the scheduler has no worker"):
            DaskExecutor(cluster.scheduler_address, workers_s=1.0)
        assert time.monotonic() - start < 15.0


def test_a_scheduler_that_goes_away_mid_sweep_is_an_error(tmp_path):
    from distributed import LocalCluster

    path = tmp_path / "robust.toml"
    path.write_text(ROBUST.read_text().replace("samples = 500", "samples = 2000"))
    design = load_design(path)
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None)
    ex = DaskExecutor(cluster.scheduler_address)

    def progress(step) -> None:
        if step.phase == "sampling" and 0 < step.done < step.total:
            cluster.close()  # the scheduler and its worker go away after the first chunk

    try:
        with pytest.raises(ToolboxError, match="went away mid-sweep"):
            sweep_design(design, executor=ex, progress=progress, search_iterations=0)
    finally:
        ex.close()
        cluster.close()
