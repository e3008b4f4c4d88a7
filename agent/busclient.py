"""Typed access to the bus: publishers with the right QoS, replies, and the fleet-side client.

Agents, the simulated fleet and the coordinator all speak through these helpers so every
sample carries its schema encoding and every receiver decodes through a counting
:class:`~odocal.schemas.bus.BusDecoder` that never raises into a Zenoh callback.

QoS: events, results, measurements, their acknowledgements and approved parameters are
published **reliable with congestion control BLOCK** (never dropped; a slow subscriber stalls
the publisher); telemetry, truth and campaign progress with **DROP** (best effort). All of a run's
publications share one priority (``DATA``), so from one session they arrive in the order they
were sent: a run's telemetry before its result.

:class:`BusClient` is what a coordinator (or any tool) uses::

    with zenoh.open(conf) as session:
        bus = BusClient(session, fleet="default")
        bus.watch_robots(lambda robot_id, alive: ...)       # liveliness, with history
        bus.subscribe("result", B.RunResult, on_result)      # every robot's results
        reply = bus.command("A", B.RunCmd(run_id="c1-A-1", procedure="circuit"))
        if reply.status == "error": print(reply.code, reply.reason)
        bus.serve_params(lambda robot_id: latest_approved.get(robot_id))
        bus.close()
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from odocal.schemas import bus as B
from odocal.schemas import keys as K

log = logging.getLogger(__name__)

RELIABLE_TYPES = (B.RunEvent, B.RunResult, B.Measurement, B.MeasurementAck, B.ApprovedParams)


def encoding(msg: B.BusMessage | type[B.BusMessage]) -> zenoh.Encoding:
    """``application/msgpack;schema=<Name>/<version>`` as a :class:`zenoh.Encoding`."""
    return zenoh.Encoding(B.encoding_of(msg))


class TypedPublisher:
    """A publisher of one message type on one key, with the QoS of that type."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        cls: type[B.BusMessage],
        reliable: bool | None = None,
    ) -> None:
        self.key = key
        self.cls = cls
        self.reliable = issubclass(cls, RELIABLE_TYPES) if reliable is None else reliable
        # a put holds the Zenoh publisher (it releases the GIL meanwhile); undeclaring it then
        # from another thread fails with "Already borrowed": the two take turns
        self._lock = threading.Lock()
        self._closed = False
        self._pub = session.declare_publisher(
            key,
            encoding=encoding(cls),
            congestion_control=(
                zenoh.CongestionControl.BLOCK if self.reliable else zenoh.CongestionControl.DROP
            ),
            reliability=zenoh.Reliability.RELIABLE,
            # one priority for everything a run produces: samples of one session and priority
            # are delivered in order, so a run's last telemetry batch arrives before its result
            priority=zenoh.Priority.DATA_LOW if cls is B.CampaignProgress else zenoh.Priority.DATA,
        )

    def put(self, msg: B.BusMessage) -> bool:
        """Publish ``msg``; ``False`` (logged) if the session is gone."""
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.key} publishes {self.cls.__name__}, not {type(msg).__name__}")
        payload = B.encode(msg)
        try:
            with self._lock:
                if self._closed:
                    return False
                self._pub.put(payload)
            return True
        except zenoh.ZError as exc:
            log.warning("publish on %s failed: %s", self.key, exc)
            return False

    @property
    def matching(self) -> bool:
        """Whether a subscriber matches this publisher now."""
        try:
            return bool(self._pub.matching_status.matching)
        except (zenoh.ZError, AttributeError):
            return False

    def wait_matching(self, timeout: float) -> bool:
        """Block until a subscriber matches (or ``timeout`` s); whether one does."""
        if self.matching:
            return True
        seen = threading.Event()
        listener = self._pub.declare_matching_listener(
            lambda status: seen.set() if status.matching else None
        )
        try:
            return self.matching or seen.wait(timeout)
        finally:
            listener.undeclare()

    def undeclare(self) -> None:
        """Undeclare once no put is running; later puts return ``False``."""
        with self._lock, contextlib.suppress(zenoh.ZError):
            if not self._closed:
                self._closed = True
                self._pub.undeclare()


def finalize(query: zenoh.Query) -> None:
    """End ``query`` now: its querier gets the final response at once instead of when the
    last Python reference goes (a reference kept by a traceback or a log record would make
    it wait its whole timeout). Call it in a ``finally`` of every queryable callback."""
    with contextlib.suppress(Exception):  # already finalised
        query.drop()


def reply(query: zenoh.Query, key: str, msg: B.BusMessage) -> None:
    """Reply ``msg`` on ``key`` (the queryable's own concrete key)."""
    query.reply(key, B.encode(msg), encoding=encoding(msg))


def reply_error(query: zenoh.Query, msg: B.BusMessage) -> None:
    """Reply ``msg`` as a Zenoh error reply."""
    query.reply_err(B.encode(msg), encoding=encoding(msg))


def _sample_encoding(obj: Any) -> str:
    enc = getattr(obj, "encoding", None)
    return str(enc) if enc is not None else ""


@functools.lru_cache(maxsize=8192)
def key_owner(key: str) -> str:
    """The robot a concrete key speaks for (``robot/<id>/…``, ``params/<id>``; ``""``: none or
    not an odocal key). Cached: a fleet's keys repeat with every sample."""
    try:
        return K.parse(key).robot
    except K.KeyExprError:
        return ""


def decode_sample(
    decoder: B.BusDecoder,
    sample: zenoh.Sample,
    expected: type | tuple[type, ...] | None,
    key: str | None = None,
) -> B.AnyMessage | None:
    """Decode a sample's payload (``None`` if rejected: logged and counted) with
    :func:`decode_payload` (``key``: the sample's, if the caller has it already)."""
    key = str(sample.key_expr) if key is None else key
    return decode_payload(
        decoder, key, sample.payload.to_bytes(), _sample_encoding(sample), expected
    )


def decode_payload(
    decoder: B.BusDecoder,
    key: str,
    data: bytes,
    encoding: str,
    expected: type | tuple[type, ...] | None,
) -> B.AnyMessage | None:
    """Decode a payload that arrived on ``key`` (``None`` if rejected: logged and counted).

    Identity comes from the key: a message on ``robot/<id>/…`` or ``params/<id>`` that names
    another robot in its ``robot_id`` is dropped and counted as ``identity`` (whoever may
    publish under a robot's keys speaks for that robot only).
    """
    msg = decoder.decode(data, expected, encoding, source=key)
    claimed = getattr(msg, "robot_id", None)
    if msg is None or claimed is None:
        return msg
    owner = key_owner(key)
    if owner and claimed != owner:
        decoder.stats["identity"] += 1
        log.warning("%s: dropped a message on %s that claims robot %r", decoder.name, key, claimed)
        return None
    return msg


def _safe(callback: Callable[..., None], what: str) -> Callable[..., None]:
    def wrapped(*args: Any) -> None:
        try:
            callback(*args)
        except Exception:  # never raise into a zenoh callback
            log.exception("%s callback failed", what)

    return wrapped


def _sid(robot_id: str) -> str:
    return robot_id if robot_id == "*" else K.check_chunk(robot_id, "robot id")


class BusClient:
    """The fleet side of the bus: discovery, commands, subscriptions, parameters, progress.

    Entities declared through the client are undeclared by :meth:`close` (the session is the
    caller's to close).
    """

    def __init__(
        self, session: zenoh.Session, fleet: str = K.DEFAULT_FLEET, name: str = "bus"
    ) -> None:
        self.session = session
        self.keys = K.Keys(fleet)
        self.decoder = B.BusDecoder(name)
        self._entities: list[Any] = []
        self._publishers: dict[str, TypedPublisher] = {}
        self._lock = threading.Lock()

    # --- discovery ---------------------------------------------------------------------------
    def robots(self, timeout: float = 1.0) -> list[str]:
        """Robot ids whose agent's liveliness token is alive now (sorted)."""
        found = set()
        for r in self.session.liveliness().get(self.keys.all_robots("alive"), timeout=timeout):
            if r.ok is not None:
                try:
                    found.add(K.robot_of(str(r.ok.key_expr)))
                except K.KeyExprError:
                    continue
        return sorted(found)

    def watch_robots(self, callback: Callable[[str, bool], None]) -> Any:
        """``callback(robot_id, alive)`` for every agent token appearing (``True``, including
        those present now) or vanishing (``False``: agent closed, killed or cut off)."""
        cb = _safe(callback, "watch_robots")

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                robot_id = K.robot_of(str(sample.key_expr))
            except K.KeyExprError:
                return
            cb(robot_id, sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(
            self.keys.all_robots("alive"), on_sample, history=True
        )
        self._entities.append(sub)
        return sub

    # --- queries -----------------------------------------------------------------------------
    def info(self, robot_id: str, timeout: float = 1.0) -> B.RobotInfo | None:
        """The robot's :class:`~odocal.schemas.bus.RobotInfo` (``None``: no agent answered)."""
        for r in self.session.get(self.keys.info(robot_id), timeout=timeout):
            if r.ok is not None:
                msg = decode_sample(self.decoder, r.ok, B.RobotInfo)
                if msg is not None:
                    return msg
        return None

    def command(self, robot_id: str, cmd: B.Cmd, timeout: float = 3.0) -> B.CmdReply:
        """Send a command; the agent's :class:`~odocal.schemas.bus.CmdReply`.

        Never raises for a missing or slow agent: returns an ``error`` reply with code
        ``no_agent`` (nobody serves the key) or ``timeout``.
        """
        command = type(cmd).__name__
        key = self.keys.cmd(robot_id)
        replies = self.session.get(
            key, payload=B.encode(cmd), encoding=encoding(cmd), timeout=timeout
        )
        got_any = False
        for r in replies:
            got_any = True
            sample = r.ok if r.ok is not None else r.err
            data = sample.payload.to_bytes()
            if r.err is not None and data == b"Timeout":
                return B.CmdReply(
                    status="error",
                    command=command,
                    robot_id=robot_id,
                    code="timeout",
                    reason=f"no answer from {robot_id} within {timeout} s",
                )
            msg = self.decoder.decode(data, B.CmdReply, _sample_encoding(sample), source=key)
            if msg is not None:
                return msg
        return B.CmdReply(
            status="error",
            command=command,
            robot_id=robot_id,
            code="no_agent" if not got_any else "bad_reply",
            reason=f"no agent serves {key}" if not got_any else "the reply could not be decoded",
        )

    def run(self, robot_id: str, cmd: B.RunCmd, timeout: float = 3.0) -> B.CmdReply:
        return self.command(robot_id, cmd, timeout)

    def stop(self, robot_id: str, reason: str = "", timeout: float = 3.0) -> B.CmdReply:
        return self.command(robot_id, B.StopCmd(reason=reason), timeout)

    def set_params(self, robot_id: str, params: Any, timeout: float = 5.0) -> B.CmdReply:
        return self.command(robot_id, B.SetParamsCmd(params=params), timeout)

    # --- subscriptions -----------------------------------------------------------------------
    def subscribe(
        self,
        topic: K.RobotTopic,
        expected: type[B.BusMessage],
        callback: Callable[[Any], None],
        robot_id: str = "*",
    ) -> Any:
        """``callback(msg)`` for every valid ``expected`` message on ``robot/<id>/<topic>``
        (``robot_id="*"``: every robot). Rejected payloads are logged and counted in
        :attr:`decoder`."""
        key = (
            self.keys.all_robots(topic)
            if robot_id == "*"
            else self.keys.robot(_sid(robot_id), topic)
        )
        cb = _safe(callback, f"subscriber {key}")

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decode_sample(self.decoder, sample, expected)
            if msg is not None:
                cb(msg)

        sub = self.session.declare_subscriber(key, on_sample)
        self._entities.append(sub)
        return sub

    def subscribe_ordered(
        self,
        handlers: dict[str, tuple[type[B.BusMessage] | None, Callable[[Any], None]]],
    ) -> Any:
        """One subscriber on ``robot/*/*`` dispatching ``{topic: (cls, callback)}``; with
        ``cls`` ``None`` the callback gets ``(key, payload bytes, encoding)`` undecoded.

        Every Zenoh subscriber runs its callbacks on its own thread, so two subscribers
        (say telemetry and result) may hand samples over out of order. Through this single
        subscriber, samples of one publisher session arrive in the order they were published
        (all of a run's publications share one priority): a run's telemetry, events and ground
        truth before its result. This callback sees every sample of the fleet, so it does
        no more than route: a topic that may be unwanted (telemetry with no recording) is best
        taken undecoded and dropped by its callback.
        """
        table = dict(handlers)
        decoder = self.decoder

        def on_sample(sample: zenoh.Sample) -> None:  # every sample of the fleet: kept lean
            key = str(sample.key_expr)
            topic = key[key.rfind("/") + 1 :]
            entry = table.get(topic)
            if entry is None:
                return
            cls, callback = entry
            data, encoding = sample.payload.to_bytes(), str(sample.encoding)
            try:
                if cls is None:
                    callback(key, data, encoding)
                else:
                    msg = decode_payload(decoder, key, data, encoding, cls)
                    if msg is not None:
                        callback(msg)
            except Exception:  # never raise into a zenoh callback
                log.exception("%s handler failed", topic)

        sub = self.session.declare_subscriber(f"{self.keys.prefix}/robot/*/*", on_sample)
        self._entities.append(sub)
        return sub

    def subscribe_params(self, callback: Callable[[B.ApprovedParams], None]) -> Any:
        """``callback(approved)`` for every ApprovedParams publication of the fleet."""
        cb = _safe(callback, "params subscriber")

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decode_sample(self.decoder, sample, B.ApprovedParams)
            if msg is not None:
                cb(msg)

        sub = self.session.declare_subscriber(self.keys.all_params(), on_sample)
        self._entities.append(sub)
        return sub

    def subscribe_progress(self, callback: Callable[[B.CampaignProgress], None]) -> Any:
        cb = _safe(callback, "progress subscriber")

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decode_sample(self.decoder, sample, B.CampaignProgress)
            if msg is not None:
                cb(msg)

        sub = self.session.declare_subscriber(self.keys.all_progress(), on_sample)
        self._entities.append(sub)
        return sub

    # --- publications ------------------------------------------------------------------------
    def publisher(self, key: str, cls: type[B.BusMessage]) -> TypedPublisher:
        """The (cached) typed publisher for ``key``."""
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = TypedPublisher(self.session, key, cls)
            return pub

    def publish_measurement(self, m: B.Measurement) -> bool:
        return self.publisher(self.keys.measure(m.robot_id), B.Measurement).put(m)

    def publish_measurement_ack(self, ack: B.MeasurementAck) -> bool:
        """Answer a measurement on ``robot/<id>/measure_ack`` (the coordinator's)."""
        return self.publisher(self.keys.measure_ack(ack.robot_id), B.MeasurementAck).put(ack)

    def publish_params(self, approved: B.ApprovedParams) -> bool:
        """Announce newly approved parameters: the robot's agent writes them at once."""
        return self.publisher(self.keys.params(approved.robot_id), B.ApprovedParams).put(approved)

    def publish_progress(self, progress: B.CampaignProgress) -> bool:
        key = self.keys.progress(progress.campaign_id)
        return self.publisher(key, B.CampaignProgress).put(progress)

    def serve_params(self, provider: Callable[[str], B.ApprovedParams | None]) -> Any:
        """Serve ``params/<id>``: ``provider(robot_id)`` returns the latest approved set (or
        ``None``: no reply, the agent keeps what the robot has)."""

        def on_query(query: zenoh.Query) -> None:
            try:
                answer(query)
            finally:
                finalize(query)

        def answer(query: zenoh.Query) -> None:
            try:
                robot_id = K.robot_of(str(query.key_expr))
            except K.KeyExprError:
                return  # a wildcard query: only concrete robots are answered
            try:
                approved = provider(robot_id)
            except Exception:
                log.exception("params provider failed for %s", robot_id)
                return
            if approved is not None:
                reply(query, self.keys.params(robot_id), approved)

        q = self.session.declare_queryable(self.keys.all_params(), on_query)
        self._entities.append(q)
        return q

    def close(self) -> None:
        """Undeclare everything this client declared."""
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
        for ent in self._entities:
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()
        self._entities.clear()
