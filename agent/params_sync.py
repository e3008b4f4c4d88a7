"""The agent's parameter handling: fetch the approved set, write it, read it back, announce.

:class:`ParamsSync` is a part of :class:`~odocal.agent.bridge.Agent`: it talks to the robot
through the agent's :attr:`~odocal.agent.bridge.Agent.link`, holds the agent's
:attr:`~odocal.agent.bridge.Agent.control` lock for each write, and announces through
:meth:`~odocal.agent.bridge.Agent.publish_event`. Parameters are validated against the
physical bounds before anything is written; the robot's answer to ``ParamsSet`` and a separate
``ParamsGet`` must both equal what was written (quantised to µm and thousandths of a count)
before the set is announced as in force (``RunEvent params_in_force``). A set approved while a
run is open waits until the run ends (:meth:`take_deferred`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import zenoh

from odocal.agent import busclient as BC
from odocal.agent import refusals
from odocal.agent.refusals import Refused
from odocal.schemas import bus as B
from odocal.schemas import params as P
from odocal.schemas import serial_protocol as sp

if TYPE_CHECKING:
    from odocal.agent.bridge import Agent

log = logging.getLogger("odocal.agent.bridge")

_PARAM_FIELDS = ("version", "wheel_radius_left_um", "wheel_radius_right_um",
                 "half_wheelbase_um", "counts_per_rev_milli")  # fmt: skip


def _same_wire(msg: sp.Params, wire: dict[str, int]) -> bool:
    return all(getattr(msg, f) == wire[f] for f in _PARAM_FIELDS)


class ParamsSync:
    """The robot's parameters in force, kept equal to the approved ones (module docstring).

    Parameters
    ----------
    agent
        The agent this is part of.
    query_timeout_s
        Timeout of the ``params/<id>`` query at a handshake.
    """

    def __init__(self, agent: Agent, query_timeout_s: float = 1.0) -> None:
        self._agent = agent
        self.query_timeout_s = query_timeout_s
        self._in_force: P.RobotParams | None = None
        self._provenance: dict[int, P.Provenance] = {}
        self._deferred: B.ApprovedParams | None = None

    @property
    def in_force(self) -> P.RobotParams | None:
        """The set read back from the robot (``None`` before the first hello, or out of bounds)."""
        return self._in_force

    def adopt(self, hello: sp.Hello) -> P.RobotParams | None:
        """Take the set a Hello reports as in force (``None`` if outside the bounds); it."""
        provenance = self._provenance.get(hello.params_version, P.Provenance(source="robot"))
        try:
            self._in_force = sp.params_from_wire(hello, provenance)
        except P.ParamsError as exc:
            self._in_force = None
            port = self._agent.port
            log.warning("%s: robot reports parameters outside the bounds: %s", port, exc)
        return self._in_force

    def sync(self) -> None:
        """Fetch the approved set (``params/<id>`` query) and apply it, if one is served."""
        approved = self._fetch_approved()
        if approved is not None:
            self.apply(approved, "query")

    def on_sample(self, sample: zenoh.Sample) -> None:
        """``params/<id>`` subscriber: apply a published set on the agent's worker."""
        msg = BC.decode_sample(self._agent.decoder, sample, B.ApprovedParams)
        if msg is not None:
            self._agent.submit(lambda: self.apply(msg, "publication"))

    def take_deferred(self) -> B.ApprovedParams | None:
        """The set that waited for the run to end (``None`` if none); it waits no more."""
        deferred, self._deferred = self._deferred, None
        return deferred

    def _fetch_approved(self) -> B.ApprovedParams | None:
        agent = self._agent
        assert agent.robot_id is not None
        key = agent.keys.params(agent.robot_id)
        try:
            replies = agent.session.get(key, timeout=self.query_timeout_s)
            for r in replies:
                if r.ok is None:
                    continue
                msg = BC.decode_sample(agent.decoder, r.ok, B.ApprovedParams)
                if msg is not None:
                    return msg
        except zenoh.ZError as exc:
            log.warning("%s: params query failed: %s", agent.port, exc)
        log.info("%s: no approved parameters served on %s: keeping the robot's", agent.port, key)
        return None

    def apply(self, approved: B.ApprovedParams, origin: str) -> None:
        """Write ``approved`` unless it is in force already, is for another robot, is out of
        bounds (logged) or a run is open (then it waits for the run's end)."""
        port = self._agent.port
        if approved.robot_id != self._agent.robot_id:
            log.warning("%s: ignoring parameters for %r", port, approved.robot_id)
            return
        try:
            wanted = sp.quantize_params(P.validate(approved.params))
        except P.ParamsError as exc:
            log.error("%s: refusing approved parameters (%s): %s", port, origin, exc)
            return
        current = self._in_force
        if current is not None and sp.params_to_wire(current) == sp.params_to_wire(wanted):
            # said again: the coordinator publishes again when it missed the announcement
            self._agent.publish_event("params_in_force", params=current, detail="already in force")
            return
        run = self._agent.runs.current
        if run is not None:
            self._deferred = approved
            log.info("%s: parameter push deferred until run %s ends", port, run.run_id)
            return
        try:
            self.write(wanted)
            log.info("%s: approved parameters v%d in force (%s)", port, wanted.version, origin)
        except Refused as exc:
            log.error("%s: approved parameters not written (%s): %s", port, origin, exc)

    def write(self, params: P.RobotParams) -> P.RobotParams:
        """Validate, write, read back and announce ``params``; the set now in force.

        Raises
        ------
        Refused
            ``out_of_bounds`` (nothing written), ``busy``, ``disconnected``, ``timeout``,
            ``robot_error`` or ``readback_mismatch``.
        """
        try:
            wanted = sp.quantize_params(P.validate(params))
        except P.ParamsError as exc:
            raise Refused("out_of_bounds", str(exc)) from None
        wire = sp.params_to_wire(wanted)
        agent = self._agent
        with agent.control:
            run = agent.runs.current
            if run is not None:
                raise Refused("busy", f"run {run.run_id} in progress")
            reply = self._request(lambda s: sp.ParamsSet(seq=s, **wire))
            if isinstance(reply, sp.Error):
                if reply.code == sp.ErrorCode.PARAMS_OUT_OF_BOUNDS:
                    raise Refused(
                        "out_of_bounds", "the robot refused the parameters as out of bounds"
                    )
                raise refusals.robot_error(reply)
            if not isinstance(reply, sp.Params) or not _same_wire(reply, wire):
                raise Refused("readback_mismatch", f"the robot stored {reply!r}, not {wire}")
            back = self._request(lambda s: sp.ParamsGet(seq=s))
            if not isinstance(back, sp.Params) or not _same_wire(back, wire):
                raise Refused("readback_mismatch", f"the robot reads back {back!r}, not {wire}")
            self._provenance[wanted.version] = wanted.provenance
            in_force = sp.params_from_wire(back, wanted.provenance)
            self._in_force = in_force
        agent.publish_event("params_in_force", params=in_force, detail="written and read back")
        return in_force

    def _request(self, build: Callable[[int], sp.Message]) -> sp.Message:
        return refusals.request(self._agent.link, build, self._agent.serial_timeout_s, retries=2)
