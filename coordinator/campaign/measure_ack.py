"""Measurements acknowledged: the coordinator says whether it stored each one, and why not.

An end-pose measurement travels on ``robot/<id>/measure`` (``odocal-coordinator measure``, the
simulator, any client). The coordinator running the campaign the run id names
(``<campaign>.<robot>.…``) answers each one it receives with a
:class:`~odocal.schemas.bus.MeasurementAck` on ``robot/<id>/measure_ack``:

* :class:`MeasurementDesk` (coordinator side) is attached after the
  :class:`~odocal.coordinator.campaign.runner.CampaignRunner`, whose bus hook stores a
  measurement only for the sender's open run. It then reads back what the store holds: the
  answer is ``stored`` only if the store holds this very measurement for that run; otherwise
  ``refused`` with the reason (:data:`~odocal.schemas.bus.MEASUREMENT_REFUSALS`: no such run,
  another robot's run, a run no longer open, a payload that is not a valid Measurement, a store
  that did not take it). What it answers is what the store says, not what it meant to do.
* :func:`deliver` (operator side) publishes measurements and waits for their answers: ``stored``
  (exit status 0), ``refused`` (:data:`REFUSED`) or none within the timeout (:data:`NO_ANSWER`:
  no coordinator runs that campaign, or nobody listens on the fleet).

Only the coordinator identity may publish on ``measure_ack`` (``deploy/gen-config.py``): an
agent cannot forge an acknowledgement.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec
import zenoh

from odocal.agent import busclient as BC
from odocal.coordinator.campaign.inbox import OPEN_RUN_STATES
from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.store import Store
from odocal.schemas import bus as B
from odocal.schemas import keys as K

log = logging.getLogger(__name__)

#: ``measure`` exit statuses: refused by the coordinator, and no answer within the timeout
#: (0: stored; 2: refused before publishing, by the command's own checks).
REFUSED, NO_ANSWER = 3, 4


def verdict(store: Store, campaign_id: str, msg: B.Measurement) -> tuple[str, str, str]:
    """``(status, code, reason)`` of ``msg`` as the store holds it now (see the module)."""
    run = msg.run_id
    row = store.run(run)
    if row is None or row.campaign_id != campaign_id:
        return "refused", "unknown_run", f"campaign {campaign_id} has no run {run!r}"
    if row.robot_id != msg.robot_id:
        return "refused", "wrong_robot", f"run {run} is robot {row.robot_id}'s"
    held = store.measurement(run)
    mine = {"x_mm": msg.x_mm, "y_mm": msg.y_mm, "theta_deg": msg.theta_deg, "source": msg.source}
    if held == mine:
        return "stored", "", f"stored for run {run} ({row.status})"
    if row.status not in OPEN_RUN_STATES:
        return "refused", "not_open", f"run {run} is {row.status}: nothing stored"
    return "refused", "not_stored", "the store did not take it (see the coordinator's log)"


class MeasurementDesk:
    """Answers every measurement of campaign ``campaign_id`` (see the module docstring).

    Construct it after the campaign's runner (hooks run in the order they were added: the
    runner's stores, this one reads back). :attr:`answered` counts the answers by code
    (``stored`` for the stored ones). :meth:`close` undeclares its subscriber and sends what
    is still queued.

    The answers are published from the desk's own thread, never from the Zenoh callback that
    received the measurement: a reliable (BLOCK) put from inside the coordinator's ordered
    subscriber, which also matches ``robot/*/measure_ack``, waits for room in that very
    subscriber's queue, which only its own callback empties. With a burst of telemetry queued
    the callback stalls, and every sample behind it (query replies included: the coordinator's
    ``RunCmd`` timed out for 5 s at a time, robot after robot, at 100 robots) waits too.
    """

    def __init__(self, store: Store, fleet_bus: FleetBus, campaign_id: str) -> None:
        self.store = store
        self.bus = fleet_bus
        self.cid = campaign_id
        self.answered: Counter[str] = Counter()
        self._decoder = B.BusDecoder("coordinator measure_ack")
        self._acks: queue.Queue[B.MeasurementAck | None] = queue.Queue()
        self._sender = threading.Thread(target=self._send, name="measure-ack", daemon=True)
        self._sender.start()
        fleet_bus.on_measurement.append(self._on_measurement)
        self._sub = fleet_bus.session.declare_subscriber(
            fleet_bus.keys.all_robots("measure"), self._on_raw
        )

    def close(self) -> None:
        """Undeclare the subscriber; publish the answers still queued (idempotent)."""
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()
        if self._sender.is_alive():
            self._acks.put(None)
            self._sender.join(5.0)

    def _send(self) -> None:
        while (ack := self._acks.get()) is not None:
            try:
                self.bus.client.publish_measurement_ack(ack)
            except Exception:  # noqa: BLE001 - one failed answer must not stop the others
                log.exception("measure_ack: publishing the answer for %s failed", ack.run_id)

    def _ours(self, run_id: object) -> bool:
        return isinstance(run_id, str) and run_id.startswith(self.cid + ".")

    def _on_measurement(self, msg: B.Measurement) -> None:
        """FleetBus hook (Zenoh thread, after the runner's): answer a valid measurement."""
        if self._ours(msg.run_id):
            status, code, reason = verdict(self.store, self.cid, msg)
            self._answer(msg.robot_id, msg.run_id, msg.t_unix_s, status, code, reason)

    def _on_raw(self, sample: zenoh.Sample) -> None:
        """Every payload on ``robot/*/measure``: answer those that are not valid measurements
        (the valid ones reach :meth:`_on_measurement`)."""
        try:
            before = Counter(self._decoder.stats)
            if BC.decode_sample(self._decoder, sample, B.Measurement) is not None:
                return
            raw = _loose(sample.payload.to_bytes())
            if not self._ours(raw.get("run_id")):
                return
            if self._decoder.stats["identity"] > before["identity"]:
                reason = f"it names robot {raw.get('robot_id')!r}, not the key's"
            else:
                reason = str(self._decoder.last_error or "not a Measurement")
            robot = K.robot_of(str(sample.key_expr))
            stamp = raw.get("t_unix_s")
            stamp = float(stamp) if isinstance(stamp, int | float) else 0.0
            self._answer(robot, raw["run_id"], stamp, "refused", "invalid", reason)
        except Exception:  # noqa: BLE001 - never raise into Zenoh
            log.exception("measure_ack: answering a malformed measurement failed")

    def _answer(
        self, robot: str, run_id: str, stamp: float, status: str, code: str, reason: str
    ) -> None:
        ack = B.MeasurementAck(
            robot_id=robot, run_id=run_id, status=status, code=code, reason=reason,
            campaign_id=self.cid, measured_unix_s=stamp, t_unix_s=time.time(),
        )  # fmt: skip
        self.answered[code or status] += 1
        log.info("measurement %s %s: %s %s %s", robot, run_id, status, code, reason)
        self._acks.put(ack)  # published by :meth:`_send` (see the class docstring)


def _loose(data: bytes) -> dict:
    """The payload as a plain map (``{}`` if it is not one): what a refusal can echo."""
    try:
        raw = msgspec.msgpack.decode(data)
    except (msgspec.DecodeError, ValueError, TypeError, RecursionError):
        return {}
    return raw if isinstance(raw, dict) else {}


# --- the operator's side ------------------------------------------------------------------------
@dataclass(frozen=True)
class Delivery:
    """One measurement sent and what became of it (``ack`` ``None``: no answer)."""

    measurement: B.Measurement
    ack: B.MeasurementAck | None
    waited_s: float

    @property
    def exit_code(self) -> int:
        if self.ack is None:
            return NO_ANSWER
        return 0 if self.ack.status == "stored" else REFUSED

    @property
    def summary(self) -> str:
        m = self.measurement
        return f"{m.robot_id} {m.run_id}: x {m.x_mm} mm, y {m.y_mm} mm, theta {m.theta_deg} deg"

    def describe(self) -> str:
        """One line: what was sent and the answer (or its absence)."""
        m, a, what = self.measurement, self.ack, self.summary
        if a is None:
            campaign = m.run_id.split(".", 1)[0]
            return (
                f"{what}: no acknowledgement within {self.waited_s:g} s: is `run-fleet` running "
                f"campaign {campaign} on this fleet and bus?"
            )
        if a.status == "stored":
            return f"{what}: stored by campaign {a.campaign_id}"
        return f"{what}: refused by campaign {a.campaign_id} ({a.code}): {a.reason}"


def deliver(
    session: zenoh.Session, fleet: str, messages: Sequence[B.Measurement], timeout: float
) -> list[Delivery]:
    """Publish ``messages`` (in order) and wait up to ``timeout`` s for each one's answer.

    Each measurement is stamped with the time it is sent (``t_unix_s``): the answer names it.
    With ``timeout`` 0 nothing is waited for (every delivery is then unanswered).
    """
    client = BC.BusClient(session, fleet, name="measure")
    acks: queue.Queue[B.MeasurementAck] = queue.Queue()
    try:
        for robot in sorted({m.robot_id for m in messages}):
            client.subscribe("measure_ack", B.MeasurementAck, acks.put, robot_id=robot)
        out = []
        for m in messages:
            m = msgspec.structs.replace(m, t_unix_s=time.time())
            pub = client.publisher(client.keys.measure(m.robot_id), B.Measurement)
            deadline = time.monotonic() + timeout
            if timeout > 0 and not pub.wait_matching(timeout):
                out.append(Delivery(m, None, timeout))  # nobody listens on this fleet
                continue
            pub.put(m)
            out.append(Delivery(m, _wait_ack(acks, m, deadline), timeout))
        return out
    finally:
        client.close()


def _wait_ack(
    acks: queue.Queue[B.MeasurementAck], m: B.Measurement, deadline: float
) -> B.MeasurementAck | None:
    while (left := deadline - time.monotonic()) > 0:
        try:
            ack = acks.get(timeout=left)
        except queue.Empty:
            return None
        if (ack.robot_id, ack.run_id, ack.measured_unix_s) == (m.robot_id, m.run_id, m.t_unix_s):
            return ack
    return None
