"""Zenoh sessions for every odocal program: options, loopback-only defaults, clean opening.

The command-line options follow the zenoh examples (``--mode``, ``--connect``, ``--listen``,
``--config FILE.json5``, ``--cfg KEY:VALUE``); what is not given gets odocal's defaults, which
keep a session on this machine:

* ``mode``: ``peer``;
* ``connect/endpoints``: the program's default (agents and simulated fleets dial the
  coordinator's hub at :data:`DEFAULT_ENDPOINT` ``tcp/127.0.0.1:7447``) unless ``--listen``
  is given (then the session is a hub others connect to, and dials nobody unless
  ``--connect`` says so); connection attempts are retried in the background every 0.1–1 s,
  so a program may start before its peer;
* ``listen/endpoints``: the program's default (the coordinator listens on
  :data:`DEFAULT_ENDPOINT`; agents listen nowhere) — never Zenoh's own default of every
  interface;
* ``scouting/multicast`` and ``scouting/gossip``: off (nothing is discovered behind your back;
  peers meet only through endpoints you name);
* ``adminspace``: on, read-only (so :func:`listen_locators` can tell the real port of a
  ``tcp/127.0.0.1:0`` listener).

A value set in the ``--config`` file is kept unless an explicit option overrides it; with a
file, its endpoints are authoritative (no default listener or connection is added).

Topology note: peers connected to a common *peer* do not route to each other. Programs that
must see each other either connect directly (agent -> coordinator, tool -> simulated fleet) or
go through a session in ``router`` mode (``--mode router`` on the hub) or connect to the hub as
``client``.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES = ("peer", "client", "router")

_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
#: Keys set to odocal's value unless the configuration file sets them.
_DEFAULTS = (
    ("scouting/multicast/enabled", False),
    ("scouting/gossip/enabled", False),
    ("connect/retry", _RETRY),
    ("adminspace/enabled", True),
)


def add_zenoh_arguments(
    parser: argparse.ArgumentParser,
    *,
    default_connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    default_listen: Sequence[str] = (),
) -> argparse.ArgumentParser:
    """Add the zenoh examples' session options to ``parser`` (in a group ``zenoh``)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=MODES, help="session mode (default: peer)")
    g.add_argument(
        "--connect",
        "-e",
        metavar="ENDPOINT",
        action="append",
        help="endpoint to connect to, repeatable "
        f"(default: {', '.join(default_connect) or 'none'})",
    )
    g.add_argument(
        "--listen",
        "-l",
        metavar="ENDPOINT",
        action="append",
        help=f"endpoint to listen on, repeatable (default: {', '.join(default_listen) or 'none'})",
    )
    g.add_argument("--config", "-c", metavar="FILE", help="a zenoh configuration file (JSON5)")
    g.add_argument(
        "--cfg",
        metavar="KEY:VALUE",
        action="append",
        default=[],
        help="set one configuration key to a JSON5 value, e.g. 'transport/link/tx/lease:2000'",
    )
    parser.set_defaults(
        _zenoh_default_connect=list(default_connect), _zenoh_default_listen=list(default_listen)
    )
    return parser


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The session configuration the parsed options of :func:`add_zenoh_arguments` describe."""
    return make_config(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.config,
        cfg=args.cfg,
        default_connect=getattr(args, "_zenoh_default_connect", [DEFAULT_ENDPOINT]),
        default_listen=getattr(args, "_zenoh_default_listen", []),
    )


def make_config(
    *,
    mode: str | None = None,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    cfg: Sequence[str] = (),
    default_connect: Sequence[str] = (),
    default_listen: Sequence[str] = (),
) -> zenoh.Config:
    """Build a :class:`zenoh.Config`: file, then odocal defaults for unset keys, then options.

    Parameters
    ----------
    mode, connect, listen
        Explicit choices (``None``: not given). ``connect=[]`` means connect nowhere.
    config_file
        A zenoh JSON5 configuration file.
    cfg
        ``KEY:VALUE`` strings, VALUE in JSON5, applied last.
    default_connect, default_listen
        Endpoints used when neither an option nor the file names any.

    Raises
    ------
    ValueError
        On a bad ``mode``, a malformed ``--cfg`` or a key zenoh does not know.
    """
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    from_file = config_file is not None
    if mode is not None and mode not in MODES:
        raise ValueError(f"mode {mode!r}: one of {', '.join(MODES)}")
    if mode is not None or _unset(conf, from_file, "mode"):
        _put(conf, "mode", mode or "peer")
    # Endpoints: explicit options win; a configuration file is authoritative otherwise (its
    # `listen/endpoints: []` cannot be told from "unset", and a default plaintext listener
    # beside a file's TLS endpoints would bypass the router's access control); without a file,
    # the program's loopback defaults apply.
    if connect is not None:
        _put(conf, "connect/endpoints", list(connect))
    elif not from_file:
        # a session told where to listen is a hub: it does not dial the default endpoint
        _put(conf, "connect/endpoints", [] if listen is not None else list(default_connect))
    if listen is not None:
        _put(conf, "listen/endpoints", list(listen))
    elif not from_file:
        _put(conf, "listen/endpoints", list(default_listen))
    for key, value in _DEFAULTS:
        if _unset(conf, from_file, key):
            _put(conf, key, value)
    for item in cfg:
        _put_cfg(conf, item)
    return conf


def _unset(conf: zenoh.Config, from_file: bool, key: str) -> bool:
    """Whether ``key`` is left to odocal's default (always, without a configuration file)."""
    if not from_file:
        return True
    try:
        value = json.loads(conf.get_json(key))
    except (zenoh.ZError, ValueError, TypeError):
        return True
    return value is None or value == [] or (key.endswith("endpoints") and isinstance(value, dict))


def _put(conf: zenoh.Config, key: str, value: object) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config {key}: {exc}") from None


def _put_cfg(conf: zenoh.Config, item: str) -> None:
    key, sep, value = item.partition(":")
    if not sep or not key:
        raise ValueError(f"--cfg {item!r}: expected KEY:VALUE")
    try:
        conf.insert_json5(key, value)
    except zenoh.ZError as exc:
        raise ValueError(f"--cfg {item!r}: {exc}") from None


def open_session(conf: zenoh.Config | None = None) -> zenoh.Session:
    """Open a session (loopback defaults if ``conf`` is ``None``). Close it, or use ``with``:
    zenoh-python keeps non-daemon threads alive until every session is closed."""
    zenoh.try_init_log_from_env()
    return zenoh.open(conf if conf is not None else make_config())


def close_session(session: zenoh.Session, join_timeout_s: float = 2.0) -> None:
    """Close ``session`` and wait (bounded) for zenoh-python's callback threads to end.

    ``Session.close()`` returns before the daemon threads that ran the session's Python
    callbacks have exited; one still unwinding when the interpreter finalises aborts the
    process ("FATAL: exception not rethrown"). Joining them first makes exits clean.
    """
    try:
        session.close()
    except zenoh.ZError as exc:
        log.debug("closing session: %s", exc)
    start = time.monotonic()
    deadline = start + join_timeout_s
    settle = 0.1  # threads of other, still open sessions never end: stop once none does
    last_change = start
    alive = _callback_threads()
    while alive and time.monotonic() < deadline and time.monotonic() - last_change < settle:
        alive[0].join(0.01)
        still = _callback_threads()
        if len(still) < len(alive):
            last_change = time.monotonic()
        alive = still


def _callback_threads() -> list[threading.Thread]:
    me = threading.current_thread()
    return [t for t in threading.enumerate() if t is not me and "pyo3-closure" in t.name]


def listen_locators(session: zenoh.Session, timeout: float = 2.0) -> list[str]:
    """The endpoints ``session`` actually listens on (a ``:0`` port resolved), via the admin
    space (enabled by :func:`make_config`)."""
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout):
        if reply.ok is None:
            continue
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict) and "locators" in info:
            return list(info["locators"])
    return []


def loopback_config(
    listen: Sequence[str] = ("tcp/127.0.0.1:0",), connect: Sequence[str] = (), mode: str = "peer"
) -> zenoh.Config:
    """A loopback-only configuration (tests, embedded hubs)."""
    return make_config(mode=mode, listen=list(listen), connect=list(connect))
