"""The store's tables: the SQL, the schema version and the rows :class:`~.database.Store` returns.

Schema (version :data:`SCHEMA_VERSION`)
---------------------------------------
``campaigns``     id, fleet, created_at (unix s), status (running|completed|failed), config (JSON)
``robots``        campaign_id, robot_id, status (pending|baseline|calibration|applying|
                  post|calibrated|failed), reason, nominal (JSON RobotParams), truth (JSON,
                  simulation only)
``runs``          run_id (text, primary key), campaign_id, robot_id, phase (baseline|calibration|
                  post), procedure (circuit|linear|umbmark), direction (ccw|cw), ordinal (index
                  within robot+phase+procedure), attempt, status (planned|running|completed|
                  aborted|failed|skipped), reason, params_version, started_at, ended_at, result
                  (the MessagePack ``RunResult`` received from the bus, validated)
``events``        run_id, seq (arrival order), received_at, payload (MessagePack RunEvent)
``measurements``  run_id (primary key), robot_id, x_mm, y_mm, theta_deg, source, received_at
``estimates``     campaign_id, robot_id, estimator, created_at, body (JSON: values, se, ci, cov)
``params``        fleet, robot_id, version, created_at, campaign_id, state (approved|in_force|
                  superseded|rolled_back), body (JSON RobotParams with provenance)
``telemetry``     run_id (primary key), received_at, body (the run's telemetry and, in
                  simulation, its ground truth, packed by the recording: at most
                  :data:`~.database.MAX_TELEMETRY_BYTES`; what rebuilds the Rerun recording)
``notes``         campaign_id, robot_id, key, body (JSON): what a campaign decided or counted
                  of a robot beyond its runs (hands-off: placements, capture check, truths)

A table added later is created when an older store is opened (``CREATE TABLE IF NOT EXISTS``):
the schema version changes only when existing tables do.
"""

from __future__ import annotations

from dataclasses import dataclass

from odocal.schemas.params import RobotParams

SCHEMA_VERSION = 1

SCHEMA_SQL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS campaigns (
    id TEXT PRIMARY KEY, fleet TEXT NOT NULL, created_at REAL NOT NULL,
    status TEXT NOT NULL, config TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS robots (
    campaign_id TEXT NOT NULL REFERENCES campaigns(id), robot_id TEXT NOT NULL,
    status TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '', nominal TEXT, truth TEXT,
    PRIMARY KEY (campaign_id, robot_id));
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY, campaign_id TEXT NOT NULL REFERENCES campaigns(id),
    robot_id TEXT NOT NULL, phase TEXT NOT NULL, procedure TEXT NOT NULL,
    direction TEXT NOT NULL, ordinal INTEGER NOT NULL, attempt INTEGER NOT NULL DEFAULT 0,
    status TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '', params_version INTEGER,
    started_at REAL, ended_at REAL, result BLOB);
CREATE INDEX IF NOT EXISTS runs_by_robot ON runs (campaign_id, robot_id, phase);
CREATE TABLE IF NOT EXISTS events (
    run_id TEXT NOT NULL, seq INTEGER NOT NULL, received_at REAL NOT NULL,
    payload BLOB NOT NULL, PRIMARY KEY (run_id, seq));
CREATE TABLE IF NOT EXISTS measurements (
    run_id TEXT PRIMARY KEY, robot_id TEXT NOT NULL, x_mm REAL NOT NULL, y_mm REAL NOT NULL,
    theta_deg REAL NOT NULL, source TEXT NOT NULL, received_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS estimates (
    campaign_id TEXT NOT NULL, robot_id TEXT NOT NULL, estimator TEXT NOT NULL,
    created_at REAL NOT NULL, body TEXT NOT NULL,
    PRIMARY KEY (campaign_id, robot_id, estimator));
CREATE TABLE IF NOT EXISTS params (
    fleet TEXT NOT NULL, robot_id TEXT NOT NULL, version INTEGER NOT NULL,
    created_at REAL NOT NULL, campaign_id TEXT NOT NULL DEFAULT '', state TEXT NOT NULL,
    body TEXT NOT NULL, PRIMARY KEY (fleet, robot_id, version));
CREATE TABLE IF NOT EXISTS telemetry (
    run_id TEXT PRIMARY KEY, received_at REAL NOT NULL, body BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS notes (
    campaign_id TEXT NOT NULL, robot_id TEXT NOT NULL, key TEXT NOT NULL, body TEXT NOT NULL,
    PRIMARY KEY (campaign_id, robot_id, key));
"""


@dataclass(frozen=True)
class RunRow:
    """One run as stored."""

    run_id: str
    campaign_id: str
    robot_id: str
    phase: str
    procedure: str
    direction: str
    ordinal: int
    attempt: int
    status: str
    reason: str
    params_version: int | None
    started_at: float | None
    ended_at: float | None
    result: bytes | None


@dataclass(frozen=True)
class ParamsRow:
    """One stored parameter version."""

    fleet: str
    robot_id: str
    version: int
    created_at: float
    campaign_id: str
    state: str
    params: RobotParams
