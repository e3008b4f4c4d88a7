"""Estimates → a new parameter version, approved in the store, in force on the robot.

The order is the safety argument: the new :class:`~odocal.schemas.params.RobotParams` is
bounded (its constructor refuses out-of-range values) and quantised to what the robot stores,
then approved in the store, then published on ``params/<id>``; it is *in force* only when the
robot's agent has written it to the robot, read it back and announced exactly that version
and those dimensions. A resumed campaign finds its approval in the store and publishes it
again instead of approving a second version.
"""

from __future__ import annotations

from collections.abc import Mapping

from odocal.coordinator.fleet_bus import FleetBus
from odocal.coordinator.results.document import estimate_from_dict
from odocal.coordinator.store import Store
from odocal.schemas.params import ParamsError, Provenance, RobotParams
from odocal.schemas.serial_protocol import quantize_params

#: Publications of an approved set before the robot counts as not confirming it.
PUBLISH_TRIES = 3
#: How long each publication waits for the agent to announce the set in force (s).
CONFIRM_TIMEOUT_S = 20.0


class ApplyError(RuntimeError):
    """The estimate could not be put in force; the message says why."""


class ParamsApplier:
    """Approves and applies one campaign's parameters, robot by robot.

    Parameters
    ----------
    store, fleet_bus
        Where approvals are kept and how the robots are reached.
    fleet, campaign_id
        The parameter history is per fleet; approvals carry the campaign as provenance.
    estimator
        The estimator whose values are applied; ``joint`` (or the first available) if the
        campaign did not produce it for a robot.
    confirm_timeout_s
        How long each publication waits for the agent's announcement before its ``info`` is
        asked (the announcement may be late behind a busy bus, or lost).
    """

    def __init__(
        self,
        store: Store,
        fleet_bus: FleetBus,
        fleet: str,
        campaign_id: str,
        estimator: str,
        confirm_timeout_s: float = CONFIRM_TIMEOUT_S,
    ) -> None:
        self.store = store
        self.confirm_timeout_s = confirm_timeout_s
        self.bus = fleet_bus
        self.fleet = fleet
        self.campaign_id = campaign_id
        self.estimator = estimator

    def choose(self, estimates: Mapping[str, dict]) -> str:
        """The estimator applied, from those the campaign produced."""
        if self.estimator in estimates:
            return self.estimator
        return "joint" if "joint" in estimates else next(iter(estimates))

    def approve(self, robot: str, estimates: Mapping[str, dict], current: RobotParams):
        """This campaign's approved set for ``robot`` (approving one if there is none yet)."""
        ours = [
            p
            for p in self.store.params_history(self.fleet, robot)
            if p.campaign_id == self.campaign_id
        ]
        if ours and ours[-1].state in ("approved", "in_force"):
            return ours[-1].params
        name = self.choose(estimates)
        est = estimate_from_dict(name, estimates[name])
        runs = self.store.runs(self.campaign_id, robot, status="completed")
        try:
            new = current.with_dimensions(
                *est.values,
                version=current.version + 1,
                provenance=Provenance(
                    source="calibration",
                    estimator=name,
                    campaign=self.campaign_id,
                    run_ids=tuple(r.run_id for r in runs),
                ),
            )
        except ParamsError as exc:
            raise ApplyError(f"estimate refused: {exc}") from None
        return self.store.approve_params(self.fleet, robot, quantize_params(new), self.campaign_id)

    def apply(self, robot: str, estimates: Mapping[str, dict], current: RobotParams) -> RobotParams:
        """Approve, publish and wait until the robot confirms the set in force."""
        approved = self.approve(robot, estimates, current)
        info = None
        for _ in range(PUBLISH_TRIES):
            self.bus.publish_params(robot, approved)
            got = self.bus.wait_params_in_force(robot, approved.version, self.confirm_timeout_s)
            if got is None:  # the announcement may be late or lost: ask the agent directly
                info = self.bus.info(robot)
                if info is not None and info.params is not None:
                    got = info.params if info.params.version >= approved.version else None
            if got is None:
                continue
            if got.dimensions() != approved.dimensions() or got.version != approved.version:
                raise ApplyError(f"robot reports other parameters in force: {got}")
            self.store.mark_in_force(self.fleet, robot, approved.version)
            return approved
        raise ApplyError(
            f"parameters v{approved.version} not confirmed in force by the agent ({_state(info)})"
        )


def _state(info) -> str:
    """What the agent last said of itself, for the error message."""
    if info is None:
        return "its info did not answer"
    version = info.params.version if info.params is not None else None
    run = f", run {info.current_run_id}" if info.current_run_id else ""
    return f"it reports state {info.state}{run}, parameters v{version}"
