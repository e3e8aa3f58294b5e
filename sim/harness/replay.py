"""Replaying a recording in rerun's viewer (native or web), and reading recordings back.

`replay` runs the viewer in its own process group and takes the group down when it ends
(Ctrl-C or SIGTERM); `check_recording` and friends read a `.rrd` and say which of the
contract's entities (`sim.harness.recording`) it holds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

from sim.harness.recording import (
    CAMERA,
    DEPTH_POINTS,
    HDA_CANDIDATES,
    HDA_DETECTIONS,
    HDA_IMAGE,
    HDA_MASK,
    HDA_SITES,
    ILS,
    LANDER,
    LANDER_BODY,
    PLOTS,
    ROCKS,
    SFM_POINTS,
    SITES,
    TERRAIN,
    TRAJ_ACTUAL,
    TRAJ_PLAN,
)


def viewer_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    """The one address that opens a served recording in rerun's web viewer.

    The page comes from ``web_port``; the data from rerun's gRPC server on ``grpc_port``
    (named in the ``url`` parameter). Through an SSH tunnel, forward both ports.
    """
    data = quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}/?url={data}"


def replay(
    path: Path,
    web: bool = False,
    web_port: int = 9090,
    grpc_port: int = 9876,
    bind: str = "127.0.0.1",
) -> int:
    """Open a recording in the rerun viewer, or (``web``) serve rerun's web viewer.

    The web viewer listens on ``bind`` (loopback unless asked otherwise). The viewer
    process stops with this one (Ctrl-C or SIGTERM).
    """
    from sim.errors import InputError

    if not path.is_file():
        raise InputError(str(path), "", "no such recording")
    for name, port in (("--web-port", web_port), ("--grpc-port", grpc_port)):
        if not 1 <= port <= 65535:
            raise InputError(name, "", f"port {port} is not in 1..65535")
    if web and web_port == grpc_port:
        raise InputError("--grpc-port", "", "must differ from --web-port")
    if web:
        cmd = [
            sys.executable, "-m", "rerun", "--serve-web", "--bind", bind,
            "--web-viewer-port", str(web_port), "--port", str(grpc_port), str(path),
        ]  # fmt: skip
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        print(f"serving {path}; open {viewer_url(web_port, grpc_port, host)}", flush=True)
        print(f"(through SSH, forward ports {web_port} and {grpc_port}; Ctrl-C stops)", flush=True)
    else:
        cmd = [sys.executable, "-m", "rerun", str(path)]
    # Its own process group: `python -m rerun` runs the viewer binary as a child, and
    # both must go when this process ends (else the next replay finds its ports taken).
    proc = subprocess.Popen(cmd, start_new_session=True)
    previous = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        _stop_group(proc)


def _stop_group(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM the process group of ``proc``; SIGKILL what is left of it after ``grace_s``."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        proc.poll()  # reap the leader, or the group never looks empty
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt


REQUIRED_ENTITIES = (
    TERRAIN,
    ROCKS,
    LANDER,
    CAMERA,
    f"{CAMERA}/rgb",
    f"{CAMERA}/depth",
    f"{CAMERA}/labels",
    TRAJ_ACTUAL,
    TRAJ_PLAN,
    SITES,
    ILS,
    DEPTH_POINTS,
    f"{LANDER_BODY}/hull",
    *(f"plots/{p}" for p in PLOTS),
)
HDA_ENTITIES = (SFM_POINTS, HDA_IMAGE, HDA_MASK, HDA_CANDIDATES, HDA_SITES, HDA_DETECTIONS)


def read_entities(path: Path) -> dict[str, dict]:
    """What a recording holds per entity path, read back with rerun's own reader.

    Returns ``{path: {"components": set, "timelines": set, "rows": int}}`` with paths
    without the leading slash.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for chunk in RrdReader(str(path)).stream():
        e = out.setdefault(
            chunk.entity_path.lstrip("/"), {"components": set(), "timelines": set(), "rows": 0}
        )
        e["components"].update(chunk.to_record_batch().schema.names)
        e["timelines"].update(chunk.timeline_names)
        e["rows"] += chunk.num_rows
    return out


def check_recording(path: Path, hda: bool = False) -> list[str]:
    """Problems with a run's recording (empty when it has every contracted entity).

    Time-varying entities must hold data on the ``sim_time`` timeline.
    """
    ents = read_entities(path)
    problems = []
    static = {TERRAIN, ROCKS, CAMERA, ILS, f"{LANDER_BODY}/hull"}
    for name in REQUIRED_ENTITIES + (HDA_ENTITIES if hda else ()):
        e = ents.get(name)
        if e is None or e["rows"] == 0:
            problems.append(f"{name}: missing")
        elif name not in static and "sim_time" not in e["timelines"]:
            problems.append(f"{name}: no data on sim_time")
    cam = ents.get(CAMERA, {"components": set()})
    if "Pinhole:resolution" not in cam["components"]:
        problems.append(f"{CAMERA}: no Pinhole")
    return problems


def pinhole_resolution(path: Path) -> tuple[int, int] | None:
    """(width, height) of the camera's Pinhole in a recording, or None."""
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(path)).stream().filter(content=f"/{CAMERA}"):
        rb = chunk.to_record_batch()
        if "Pinhole:resolution" in rb.schema.names:
            w, h = rb.column("Pinhole:resolution").to_pylist()[0][0]
            return int(w), int(h)
    return None
