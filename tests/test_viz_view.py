"""``auvgraph view`` (auvgraph.viz.view): command lines, result checks, the loopback web server."""

from __future__ import annotations

import json
import socket
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from auvgraph.errors import MissionFormatError  # noqa: E402
from auvgraph.io.results import Result  # noqa: E402
from auvgraph.io.tables import Manifest, Mission, Table  # noqa: E402
from auvgraph.viz import view  # noqa: E402
from auvgraph.viz.recording import write_recording  # noqa: E402


def tiny_mission(name: str = "view-test") -> Mission:
    t = 0.5 * np.arange(20)
    z = np.zeros(20)
    attitude = Table.from_arrays("attitude", t=t, roll=z, pitch=z, yaw=z)
    truth = Table.from_arrays("truth", t=t, north=t, east=z, down=0.2 * t, vn=z + 1, ve=z, vd=z + 0.2,
                              roll=z, pitch=z, yaw=z)
    return Mission(Manifest(name=name, streams={}), {"attitude": attitude, "truth": truth})


def tiny_result(method: str, mission: str = "view-test") -> Result:
    t = 0.5 * np.arange(20)
    z = np.zeros(20)
    traj = Table.from_arrays("trajectory", t=t, north=t + 0.1, east=z, down=0.2 * t, vn=z + 1, ve=z, vd=z + 0.2,
                             sigma_north=z + 1, sigma_east=z + 1, sigma_down=z + 0.1)
    cur = Table.from_arrays("currents", depth=[1.0, 2.0], cn=[0.1, 0.2], ce=[0.0, 0.0], sigma_cn=[0.01, 0.01],
                            sigma_ce=[0.01, 0.01])
    return Result(traj, cur, {"method": method, "mission": mission})


def make_result_dir(root: Path, method: str, mission: str = "view-test", rrd: bool = True,
                    name: str | None = None) -> Path:
    d = root / (name or method)
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({"format": "auvgraph-result/1", "method": method, "mission": mission}))
    if rrd:
        write_recording(d / "recording.rrd", tiny_mission(mission), [tiny_result(method, mission)])
    return d


def test_native_command_opens_the_files():
    cmd = view.build_view_command(["a.rrd", "b.rrd", "layout.rbl"], display=True, port=9090, rerun="/x/rerun")
    assert cmd == ["/x/rerun", "--bind", "127.0.0.1", "a.rrd", "b.rrd", "layout.rbl"]


def test_web_command_binds_loopback_only():
    cmd = view.build_view_command(["a.rrd"], display=False, port=9123, rerun="rerun")
    assert cmd[:2] == ["rerun", "--serve-web"]
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--web-viewer-port") + 1] == "9123"
    assert cmd[cmd.index("--port") + 1] == "9124"
    assert cmd[-1] == "a.rrd" and "0.0.0.0" not in cmd and "--web-viewer" not in cmd  # no browser spawned
    cmd = view.build_view_command(["a.rrd"], display=False, port=9123, grpc_port=7000)
    assert cmd[cmd.index("--port") + 1] == "7000"
    assert view.web_viewer_url(9123, 7000) == \
        "http://127.0.0.1:9123/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A7000%2Fproxy"


def test_display_detection():
    assert view.has_display({"DISPLAY": ":0"})
    assert view.has_display({"WAYLAND_DISPLAY": "wayland-0"})
    assert not view.has_display({"DISPLAY": ""})
    assert not view.has_display({})


def test_result_checks(tmp_path):
    a = make_result_dir(tmp_path, "graph")
    b = make_result_dir(tmp_path, "thesis")
    files, labels, mission = view.result_recordings([a, b])
    assert files == [a / "recording.rrd", b / "recording.rrd"] and labels == ["graph", "thesis"]
    assert mission == "view-test"
    with pytest.raises(MissionFormatError, match="recording.rrd"):
        view.result_recordings([make_result_dir(tmp_path, "dvl", rrd=False)])
    with pytest.raises(MissionFormatError, match="summary.json"):
        view.result_recordings([tmp_path / "nowhere"])
    other = make_result_dir(tmp_path, "unaided", mission="another")
    with pytest.raises(MissionFormatError, match="another"):
        view.result_recordings([a, other])


def test_combined_blueprint_and_shared_recording_id(tmp_path, verify_recording):
    a = make_result_dir(tmp_path, "graph")
    b = make_result_dir(tmp_path, "thesis")
    for recording in (a / "recording.rrd", b / "recording.rrd"):
        verify_recording(recording)
    ids = {store.recording_id for f in (a, b) for store in RrdReader(f / "recording.rrd").recordings()}
    assert len(ids) == 1  # one mission -> one recording id -> merged in the viewer
    assert view.recorded_labels(a / "recording.rrd") == ["graph"]
    out = view.write_combined_blueprint([a / "recording.rrd", b / "recording.rrd"], tmp_path / "both.rbl")
    verify_recording(out)
    (bp,) = RrdReader(out).blueprints()
    assert bp.application_id == "auvgraph"
    text = ""
    for chunk in RrdReader(out).stream(store=bp).to_chunks():
        batch = chunk.to_record_batch()
        text += " ".join(str(batch.column(i).to_pylist()) for i, f in enumerate(batch.schema)
                         if "string" in str(f.type) or "utf8" in str(f.type))
    for label in ("graph", "thesis"):
        assert f"plots/velocity/{label}/vn" in text  # each solution's series in the velocity views


def test_repeated_method_is_relabelled_in_a_copy(tmp_path):
    a = make_result_dir(tmp_path, "graph", name="run_a")
    b = make_result_dir(tmp_path, "graph", name="run_b")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    files = view.distinct_labels([a / "recording.rrd", b / "recording.rrd"], scratch)
    assert files[0] == a / "recording.rrd" and files[1].parent == scratch
    assert view.recorded_labels(files[1]) == ["graph_run_b"]
    original = {str(c.entity_path) for c in RrdReader(b / "recording.rrd").stream().to_chunks()}
    renamed = {str(c.entity_path) for c in RrdReader(files[1]).stream().to_chunks()}
    assert renamed == {p.replace("/graph", "/graph_run_b") for p in original}
    (store,) = RrdReader(files[1]).recordings()
    (first,) = RrdReader(a / "recording.rrd").recordings()
    assert store.recording_id == first.recording_id  # still merges with the others


def test_relabel_entity_path_only_touches_label_positions():
    from auvgraph.viz.recording import relabel_entity_path

    assert relabel_entity_path("/world/graph/track", "graph", "g2") == "/world/g2/track"
    assert relabel_entity_path("plots/velocity/graph/vn", "graph", "g2") == "/plots/velocity/g2/vn"
    assert relabel_entity_path("/diagnostics/residuals/graph/imu", "graph", "g2") == "/diagnostics/residuals/g2/imu"
    assert relabel_entity_path("/diagnostics/imu/fx", "imu", "g2") == "/diagnostics/imu/fx"
    assert relabel_entity_path("/world/truth/track", "graph", "g2") == "/world/truth/track"


class _FakeProc:
    def __init__(self):
        self.stopped = False

    def wait(self):
        raise KeyboardInterrupt


def test_run_view_native_and_web_paths(tmp_path, monkeypatch, capsys):
    a = make_result_dir(tmp_path, "graph")
    calls = []
    monkeypatch.setattr(view, "find_rerun_binary", lambda: "/fake/rerun")
    monkeypatch.setattr(view, "has_display", lambda environ=None: True)
    monkeypatch.setattr(view.subprocess, "call", lambda cmd, env=None: calls.append(cmd) or 0)
    assert view.run_view(Namespace(results=[a], web=False, port=9090)) == 0
    (cmd,) = calls
    assert cmd[:3] == ["/fake/rerun", "--bind", "127.0.0.1"]
    assert cmd[3] == str(a / "recording.rrd") and cmd[4].endswith(".rbl")

    started, stopped = [], []
    proc = _FakeProc()
    monkeypatch.setattr(view, "start_web_viewer", lambda paths, port, grpc, rerun=None: started.append((paths, port, grpc)) or proc)
    monkeypatch.setattr(view, "stop_viewer", lambda p: stopped.append(p))
    assert view.run_view(Namespace(results=[a], web=True, port=9555)) == 0  # --web wins over the display
    assert started[0][1] == 9555 and stopped == [proc]
    assert "http://127.0.0.1:9555/" in capsys.readouterr().out


def _listening(port: int) -> list[str]:
    """Local addresses (hex, from /proc/net/tcp*) listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            address, hex_port = fields[1].rsplit(":", 1)
            if fields[3] == "0A" and int(hex_port, 16) == port:  # 0A = LISTEN
                found.append(address)
    return found


def _non_loopback_address() -> str | None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: no packet is sent for a UDP connect
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if address.startswith("127.") else address


def _save_served_recording(grpc_port: int, out: Path, timeout_s: float = 15.0) -> set[str]:
    """Entity paths of what the server streams: a second rerun saves it (loopback only)."""
    import os
    import signal
    import subprocess
    import warnings

    cmd = [view.find_rerun_binary(), f"rerun+http://127.0.0.1:{grpc_port}/proxy", "--save", str(out),
           "--bind", "127.0.0.1", "--port", str(view.free_port())]
    saver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    entities: set[str] = set()
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and "/world/graph/uncertainty/sigma2" not in entities:
            time.sleep(0.5)
            if out.exists() and out.stat().st_size > 0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # no footer yet: the saver is still running
                    try:
                        entities = {str(c.entity_path) for c in RrdReader(out).stream().to_chunks()}
                    except Exception:  # a half-written last message; try again
                        entities = set()
    finally:
        os.killpg(saver.pid, signal.SIGTERM)
        saver.wait(timeout=10)
    return entities


@pytest.mark.skipif(view.find_rerun_binary() is None, reason="rerun binary not installed")
def test_web_server_answers_on_loopback_only_and_stops(tmp_path):
    if not Path("/proc/net/tcp").exists():
        pytest.skip("needs /proc/net/tcp to inspect listening sockets")
    a = make_result_dir(tmp_path, "graph")
    port, grpc_port = view.free_port(), view.free_port()
    while grpc_port == port:
        grpc_port = view.free_port()
    proc = view.start_web_viewer([a / "recording.rrd"], port, grpc_port, timeout_s=30)
    try:
        assert view.http_answers(f"http://127.0.0.1:{port}/")
        for p in (port, grpc_port):
            addresses = _listening(p)
            assert addresses, f"nothing listens on {p}"
            assert set(addresses) == {"0100007F"}, addresses  # 127.0.0.1 only, no 0.0.0.0 / ::
        served = _save_served_recording(grpc_port, tmp_path / "served.rrd")
        assert served == {str(c.entity_path) for c in RrdReader(a / "recording.rrd").stream().to_chunks()}
        other = _non_loopback_address()
        if other is not None:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                s.settimeout(2.0)
                assert s.connect_ex((other, port)) != 0
    finally:
        view.stop_viewer(proc)
    assert proc.poll() is not None
    deadline = time.monotonic() + 5
    while _listening(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _listening(port)
    assert not view.http_answers(f"http://127.0.0.1:{port}/", timeout_s=0.5)


def test_start_web_viewer_reports_a_failed_start(tmp_path):
    if view.find_rerun_binary() is None:
        pytest.skip("rerun binary not installed")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        with pytest.raises(view.ViewerError):
            view.start_web_viewer([tmp_path / "missing.rrd"], port, view.free_port(), timeout_s=8)
