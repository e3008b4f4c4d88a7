"""Where a campaign's Rerun recording goes: ``--rerun {save,serve,connect,off}``.

``save``     write ``DIR/fleet.rrd`` (open later with ``rerun DIR/fleet.rrd``).
``serve``    start the ``rerun`` binary as a child, ``rerun --serve-web --bind 127.0.0.1 --port G
             --web-viewer-port W``: its gRPC proxy **and** its web viewer listen on the bind
             address only (checked: both sockets are 127.0.0.1); the recording streams to it
             and is also written to ``DIR/fleet.rrd``. A browser opens
             ``http://127.0.0.1:W/?url=rerun+http://127.0.0.1:G/proxy``. Without the binary:
             the SDK's in-process ``GrpcServerSink(bind_ip=...)`` (honours the bind address)
             plus ``rr.serve_web_viewer``, whose HTTP server binds 0.0.0.0 (no host argument
             in rerun-sdk 0.41; checked).
``connect``  stream to a running viewer or proxy at ``--rerun-url`` (default
             ``rerun+http://127.0.0.1:9876/proxy``) and write the file; fails at once if
             nothing listens there (rerun would otherwise block ~11 s at exit and drop data).
``off``      nothing is created.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import socket
import subprocess
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import rerun as rr

SinkKind = Literal["save", "serve", "connect", "off"]
SINKS: tuple[str, ...] = ("save", "serve", "connect", "off")
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"


class RerunSinkError(RuntimeError):
    """A sink could not be set up (no viewer listening, server failed to start)."""


@dataclass(frozen=True)
class SinkSpec:
    """Where the recording goes. ``path``: the ``.rrd`` file (``save``; a copy for
    ``serve``/``connect``); ``url``: the viewer for ``connect``; ``bind``, ``grpc_port``,
    ``web_port``: the ``serve`` sockets (port 0 picks a free one)."""

    kind: SinkKind = "save"
    path: Path | None = None
    url: str = DEFAULT_URL
    bind: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    server_memory_limit: str = "2GiB"

    def __post_init__(self) -> None:
        if self.kind not in SINKS:
            raise ValueError(f"rerun sink: expected one of {SINKS}, got {self.kind!r}")
        if self.kind == "save" and self.path is None:
            raise ValueError("rerun sink 'save' needs a path")


def rerun_binary() -> str | None:
    """The ``rerun`` binary itself (``.venv/bin/rerun`` is a Python wrapper that runs it as a
    grandchild, which would survive ``terminate()``); ``RERUN_CLI_PATH`` overrides."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env and Path(env).exists():
        return env
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).with_name("rerun")
        if binary.exists():
            return str(binary)
    return shutil.which("rerun")


def free_port(host: str) -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def host_port(url: str) -> tuple[str, int]:
    """``(host, port)`` of a ``rerun+http://host:port/proxy`` URL."""
    rest = url.split("://", 1)[-1].split("/", 1)[0]
    host, _, port = rest.rpartition(":")
    return (host.strip("[]") or "127.0.0.1", int(port) if port else 9876)


def is_listening(host: str, port: int, timeout: float = 0.5) -> bool:
    """Whether a TCP connection to ``host:port`` succeeds."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def stop_process(proc: subprocess.Popen | None) -> None:
    """Terminate ``proc`` (kill after 10 s) and reap it."""
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def start_viewer_server(
    binary: str,
    bind: str,
    grpc_port: int,
    web_port: int,
    *,
    memory_limit: str = "2GiB",
    extra: tuple[str, ...] = (),
    log: Path | None = None,
    timeout: float = 20.0,
) -> subprocess.Popen:
    """Start ``rerun --serve-web`` (gRPC proxy + web viewer) on ``bind``; return once both
    ports accept connections. ``extra``: files to load (``.rrd``, ``.rbl``)."""
    cmd = [binary, "--serve-web", "--bind", bind, "--port", str(grpc_port)]
    cmd += ["--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit, *extra]
    out = open(log, "wb") if log else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    if log:
        out.close()
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind  # noqa: S104
    deadline = time.monotonic() + timeout
    while not (is_listening(host, grpc_port) and is_listening(host, web_port)):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_process(proc)
            tail = log.read_text(errors="replace")[-800:] if log else ""
            raise RerunSinkError(f"rerun serve: `{' '.join(cmd)}` did not start. {tail}")
        time.sleep(0.05)
    return proc


@dataclass
class OpenSinks:
    """What :func:`open_sinks` set up: URLs to print and the ``serve`` child, if any."""

    grpc_url: str | None = None
    viewer_url: str | None = None
    server: subprocess.Popen | None = None


def open_sinks(rec: rr.RecordingStream, spec: SinkSpec, blueprint: Any) -> OpenSinks:
    """Point ``rec`` at the sinks of ``spec`` (with ``blueprint`` as the default blueprint)."""
    sinks: list[Any] = []
    out = OpenSinks()
    if spec.path is not None:
        Path(spec.path).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(spec.path)))
    if spec.kind == "connect":
        if not is_listening(*host_port(spec.url), timeout=2.0):
            raise RerunSinkError(
                f"rerun connect: nothing is listening at {spec.url}; start a viewer first "
                "(`rerun`, or `rerun --serve-web --bind 127.0.0.1`) or use --rerun save"
            )
        out.grpc_url = spec.url
        sinks.append(rr.GrpcSink(spec.url))
    elif spec.kind == "serve":
        gport = spec.grpc_port or free_port(spec.bind)
        wport = spec.web_port or free_port(spec.bind)
        host = "127.0.0.1" if spec.bind in ("0.0.0.0", "::") else spec.bind  # noqa: S104
        out.grpc_url = f"rerun+http://{host}:{gport}/proxy"
        out.viewer_url = f"http://{host}:{wport}/?url={out.grpc_url}"
        binary = rerun_binary()
        if binary is None:
            warnings.warn(
                "rerun binary not found: serving in-process; the web viewer binds 0.0.0.0",
                stacklevel=3,
            )
            rr.serve_web_viewer(web_port=wport, open_browser=False, connect_to=out.grpc_url)
            mem = spec.server_memory_limit
            sinks.append(rr.GrpcServerSink(bind_ip=spec.bind, port=gport, server_memory_limit=mem))
        else:
            log = Path(spec.path).with_name("rerun-serve.log") if spec.path else None
            out.server = start_viewer_server(
                binary, spec.bind, gport, wport, memory_limit=spec.server_memory_limit, log=log
            )
            sinks.append(rr.GrpcSink(out.grpc_url))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except BaseException:
        stop_process(out.server)
        raise
    return out


def add_rerun_arguments(
    parser: argparse.ArgumentParser, default: str = "save"
) -> argparse.ArgumentParser:
    """Add ``--rerun {save,serve,connect,off}`` and its options (shared by ``run-fleet``,
    ``report`` (default ``off``) and ``odocal-sim run``)."""
    g = parser.add_argument_group("Rerun recording")
    g.add_argument(
        "--rerun",
        choices=SINKS,
        default=default,
        help=f"save: write OUT/fleet.rrd; serve: web viewer on --rerun-bind (also "
        f"saves); connect: stream to a running viewer at --rerun-url (also saves); off: none "
        f"(default: {default})",
    )
    g.add_argument("--rerun-path", type=Path, help="the .rrd file (default OUT/fleet.rrd)")
    g.add_argument(
        "--rerun-full-rate",
        action="store_true",
        help="record every sample (default: trajectories within 0.25 mm, line sensors at full "
        "rate around the tick crossings, the other series thinned: a 100-robot campaign in "
        "under 100 MB instead of 500)",
    )
    g.add_argument("--rerun-url", default=DEFAULT_URL, help=f"viewer for connect ({DEFAULT_URL})")
    g.add_argument(
        "--rerun-bind",
        default="127.0.0.1",
        help="serve: address the gRPC proxy and web viewer listen on (default 127.0.0.1; "
        "0.0.0.0 exposes both to the network)",
    )
    g.add_argument("--rerun-port", type=int, default=9876, help="serve: gRPC port (0 = any)")
    g.add_argument("--rerun-web-port", type=int, default=9090, help="serve: web port (0 = any)")
    return parser


def sink_from_args(args: argparse.Namespace, out_dir: str | Path | None) -> SinkSpec:
    """The :class:`SinkSpec` the parsed ``--rerun*`` options describe (file: ``--rerun-path``,
    else ``out_dir/fleet.rrd``, else none for ``serve``/``connect``)."""
    kind = getattr(args, "rerun", "save") or "save"
    if kind == "off":
        return SinkSpec(kind="off")
    path = getattr(args, "rerun_path", None)
    if path is None and out_dir is not None:
        path = Path(out_dir) / "fleet.rrd"
    return replace(
        SinkSpec(kind=kind, path=path),
        url=getattr(args, "rerun_url", DEFAULT_URL) or DEFAULT_URL,
        bind=getattr(args, "rerun_bind", "127.0.0.1"),
        grpc_port=getattr(args, "rerun_port", 9876),
        web_port=getattr(args, "rerun_web_port", 9090),
    )
