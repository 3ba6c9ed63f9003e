"""``auvgraph view RESULT...``: open the recordings of one mission's results together.

Each result directory holds ``recording.rrd`` (``auvgraph smooth --rrd``). The
recordings of one mission share a recording id (:func:`recording_id_for`), so the
viewer merges them into one recording with every solution overlaid; a blueprint
(``.rbl``) for the union of their labels is written beside them in a temporary
directory and opened with them.

With a display (``DISPLAY`` or ``WAYLAND_DISPLAY`` set) the native viewer is started;
otherwise, or with ``--web``, the ``rerun`` binary serves the recordings and the web
viewer, and the address is printed; the server runs until Ctrl-C. Every socket the
viewer opens is bound to 127.0.0.1 (``--bind 127.0.0.1``: the binary's default is
0.0.0.0, for the native viewer's gRPC server as well).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import quote

from auvgraph.errors import AuvgraphError, MissionFormatError
from auvgraph.io.results import read_summary

LOOPBACK = "127.0.0.1"


class ViewerError(AuvgraphError):
    """The viewer could not be started (port in use, the server exited, ...)."""


class ViewerNotFoundError(ViewerError):
    """The ``rerun`` viewer binary (from rerun-sdk) is not installed."""


def find_rerun_binary() -> str | None:
    """The ``rerun`` viewer executable: the one inside rerun-sdk's ``rerun_cli`` package,
    else ``rerun`` beside this Python (the venv's), else the one on PATH.

    The package's own executable comes first because the ``rerun`` entry point is a
    Python wrapper that runs it as a child: stopping the wrapper alone would leave the
    server running.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.submodule_search_locations:
        for folder in spec.submodule_search_locations:
            inner = Path(folder) / ("rerun.exe" if os.name == "nt" else "rerun")
            if inner.is_file() and os.access(inner, os.X_OK):
                return str(inner)
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


def has_display(environ: Mapping[str, str] | None = None) -> bool:
    """True when an X11 or Wayland display is available for the native viewer."""
    env = os.environ if environ is None else environ
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def build_view_command(paths: Sequence[str | Path], display: bool, port: int, *,
                       grpc_port: int | None = None, rerun: str = "rerun") -> list[str]:
    """The ``rerun`` command line that shows ``paths`` (.rrd and .rbl files).

    ``display``: the native viewer; it also opens a gRPC server (port 9876), which the
    binary binds to 0.0.0.0 unless told otherwise, so it gets ``--bind 127.0.0.1``
    too. Otherwise ``--serve-web`` with the web viewer on ``port`` and the gRPC data
    server on ``grpc_port`` (default ``port + 1``), both bound to 127.0.0.1.
    """
    files = [str(p) for p in paths]
    if display:
        return [rerun, "--bind", LOOPBACK, *files]
    grpc = port + 1 if grpc_port is None else grpc_port
    return [rerun, "--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(port),
            "--port", str(grpc), *files]


def web_viewer_url(port: int, grpc_port: int) -> str:
    """The address that opens the served recordings in a browser."""
    proxy = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
    return f"http://{LOOPBACK}:{port}/?url={quote(proxy, safe='')}"


def start_web_viewer(paths: Sequence[str | Path], port: int, grpc_port: int, *,
                     rerun: str | None = None, timeout_s: float = 20.0) -> subprocess.Popen:
    """Start ``rerun --serve-web`` on 127.0.0.1 and wait until the web viewer answers.

    Returns the running process; stop it with :func:`stop_viewer`. Raises
    :class:`ViewerNotFoundError` without the binary, :class:`ViewerError` if it does
    not come up.
    """
    binary = rerun or find_rerun_binary()
    if binary is None:
        raise ViewerNotFoundError("the rerun viewer binary was not found; install rerun-sdk")
    cmd = build_view_command(paths, display=False, port=port, grpc_port=grpc_port, rerun=binary)
    # The server's log goes to an anonymous file (a pipe could fill and block it); its
    # own session (process group) lets stop_viewer end any child it starts as well.
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                env=_quiet_env(), start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                log.seek(0)
                lines = log.read().decode(errors="replace").strip().splitlines()
                raise ViewerError(f"rerun exited with status {proc.returncode}: {lines[-1] if lines else ''}")
            if http_answers(f"http://{LOOPBACK}:{port}/"):
                return proc
            time.sleep(0.2)
        stop_viewer(proc)
    raise ViewerError(f"the web viewer did not answer on {LOOPBACK}:{port} within {timeout_s:.0f} s")


def http_answers(url: str, timeout_s: float = 1.0) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            return 200 <= response.status < 500
    except (urllib.error.URLError, OSError):
        return False


def stop_viewer(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Terminate a viewer started by :func:`start_web_viewer`: its process group only."""
    _signal_group(proc, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _signal_group(proc, signal.SIGKILL)
        proc.wait()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        if hasattr(os, "killpg"):
            os.killpg(proc.pid, sig)  # the group start_web_viewer created (pgid == pid)
        elif proc.poll() is None:
            proc.send_signal(sig)
    except ProcessLookupError:
        pass


def _quiet_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("RERUN_ANALYTICS", "0")
    return env


def result_recordings(results: Sequence[str | Path]) -> tuple[list[Path], list[str], str]:
    """Recording files, labels (method names) and the mission name of result directories.

    Raises :class:`MissionFormatError` for a directory without summary.json or
    recording.rrd, or when the results belong to different missions.
    """
    files, labels, missions = [], [], []
    for directory in map(Path, results):
        summary_file = directory / "summary.json"
        summary = read_summary(directory)
        rrd = directory / "recording.rrd"
        if not rrd.is_file():
            raise MissionFormatError(rrd, "does not exist; run `auvgraph smooth ... --rrd` to write it")
        mission = str(summary.get("mission", ""))
        if missions and mission != missions[0]:
            raise MissionFormatError(summary_file, f"is a result of mission {mission!r}, the others of "
                                     f"{missions[0]!r}; view one mission at a time")
        files.append(rrd)
        labels.append(str(summary.get("method", directory.name)))
        missions.append(mission)
    return files, labels, missions[0] if missions else ""


def recorded_labels(rrd: Path) -> list[str]:
    """The solution labels in a recording: the ``world/<label>/track`` entities except truth."""
    from rerun.chunk import RrdReader

    from auvgraph.viz.blueprint import TRUTH_LABEL

    labels: set[str] = set()
    for chunk in RrdReader(rrd).stream().to_chunks():
        parts = str(chunk.entity_path).strip("/").split("/")
        if len(parts) == 3 and parts[0] == "world" and parts[2] == "track" and parts[1] != TRUTH_LABEL:
            labels.add(parts[1])
    return sorted(labels)


def write_combined_blueprint(rrd_files: Sequence[Path], out: Path) -> Path:
    """A blueprint (.rbl) laying out every solution found in ``rrd_files``."""
    from auvgraph.viz.blueprint import default_blueprint
    from auvgraph.viz.recording import APPLICATION_ID

    labels: list[str] = []
    for f in rrd_files:
        labels += [name for name in recorded_labels(f) if name not in labels]
    default_blueprint(labels, truth=True).save(APPLICATION_ID, str(out))
    return out


def distinct_labels(rrd_files: Sequence[Path], scratch: Path) -> list[Path]:
    """The recordings, with copies (in ``scratch``) where a solution label repeats.

    Two results of one method (say two ``graph`` runs with other options) would share
    their entities in the merged recording; the later one is renamed
    ``<label>_<result directory>`` in a copy.
    """
    from auvgraph.viz.recording import entity_label, relabel_recording

    seen: set[str] = set()
    out: list[Path] = []
    for i, f in enumerate(rrd_files):
        for label in recorded_labels(f):
            if label in seen:
                new = entity_label(f"{label}_{f.parent.name}")
                while new in seen:
                    new += "_"
                f = relabel_recording(f, scratch / f"relabelled_{i}_{new}.rrd", label, new)
                label = new
            seen.add(label)
        out.append(Path(f))
    return out


def run_view(args) -> int:
    """Open the recordings of ``args.results``; see the module docstring.

    ``args``: ``results`` (list of directories), ``web`` (bool), ``port`` (web viewer
    port on 127.0.0.1; the gRPC data server uses the next one if free).
    """
    files, _, _ = result_recordings(args.results)
    binary = find_rerun_binary()
    if binary is None:
        raise ViewerNotFoundError("the rerun viewer binary was not found; install rerun-sdk")
    display = has_display() and not getattr(args, "web", False)
    with tempfile.TemporaryDirectory(prefix="auvgraph-view-") as tmp:
        files = distinct_labels(files, Path(tmp))
        paths = [*files, write_combined_blueprint(files, Path(tmp) / "auvgraph.rbl")]
        if display:
            return subprocess.call(build_view_command(paths, True, args.port, rerun=binary), env=_quiet_env())
        port = int(args.port)
        if not _port_free(port):
            raise ViewerError(f"port {port} on {LOOPBACK} is in use; choose another with --port")
        grpc_port = port + 1 if _port_free(port + 1) else free_port()
        proc = start_web_viewer(paths, port, grpc_port, rerun=binary)
        print(f"Rerun web viewer: {web_viewer_url(port, grpc_port)}  (Ctrl-C to stop)", flush=True)
        previous = _exit_on_termination()
        try:
            return proc.wait()
        except (KeyboardInterrupt, SystemExit):
            return 0
        finally:
            stop_viewer(proc)
            _restore_handlers(previous)


def _exit_on_termination() -> dict:
    """While serving, turn SIGTERM / SIGHUP into SystemExit so that the server (in its own
    session, out of reach of the terminal's signals) is stopped too. Returns the old handlers."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}

    def _exit(signum, frame):
        raise SystemExit(128 + signum)

    sigs = [signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])
    return {sig: signal.signal(sig, _exit) for sig in sigs}


def _restore_handlers(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True
