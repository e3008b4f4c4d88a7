"""The coordinator's store: one SQLite file (WAL) holding everything a campaign produced.

Written before it is acted on: a run is ``planned`` before its command is sent, ``running``
once the robot accepted it, and ``completed`` only in the same transaction that stores its
result payload. ``run-fleet --resume`` redoes exactly the runs that are not ``completed``.
The tables: :mod:`odocal.coordinator.store.schema`.

All writes go through short transactions; a full or read-only disk raises :class:`StoreError`
with the SQLite reason and leaves the previous state intact (SQLite's atomic commit).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import closing, contextmanager
from pathlib import Path

import msgspec

from odocal.coordinator.store.schema import SCHEMA_SQL, SCHEMA_VERSION, ParamsRow, RunRow
from odocal.schemas.params import RobotParams, validate

#: The largest telemetry body :meth:`Store.put_telemetry` keeps for one run.
MAX_TELEMETRY_BYTES = 4 << 20


class StoreError(RuntimeError):
    """The store could not be written or read (disk full, read-only, corrupt, wrong schema)."""


def _params_json(p: RobotParams) -> str:
    return msgspec.json.encode(p).decode()


class Store:
    """A campaign store on one SQLite file. Use as a context manager or call :meth:`close`.

    Thread-safe: one connection guarded by a lock (bus callbacks write from Zenoh's threads).

    Parameters
    ----------
    path
        The database file; created with its schema if missing.
    clock
        Source of timestamps (unix seconds), injectable for tests.
    """

    def __init__(self, path: str | Path, clock=time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        try:
            self._lock = threading.RLock()
            self._db = sqlite3.connect(
                self.path, timeout=10.0, isolation_level=None, check_same_thread=False
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA_SQL)
            row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if row is None:
                self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
            elif int(row[0]) != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema {row[0]}, this odocal reads {SCHEMA_VERSION}"
                )
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: {exc}") from exc

    @classmethod
    def existing(cls, path: str | Path) -> Store:
        """Open a store that must already exist; a missing file or one that is not an odocal
        store is refused without writing a byte."""
        path = Path(path)
        if not path.is_file():
            raise StoreError(f"{path}: no store here (run a campaign first, or pass --store)")
        try:
            with closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master")}
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: not an odocal store ({exc}); nothing was written") from None
        if not {"meta", "campaigns", "robots", "runs"} <= tables:
            raise StoreError(f"{path}: not an odocal store (no odocal tables); nothing was written")
        return cls(path)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock, self._raw_tx() as db:
            yield db

    @contextmanager
    def _raw_tx(self) -> Iterator[sqlite3.Connection]:
        try:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")
        except sqlite3.Error as exc:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise StoreError(f"{self.path}: {exc}") from exc

    def _query(self, sql: str, args: Sequence = ()) -> list[tuple]:
        try:
            with self._lock:
                return self._db.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: {exc}") from exc

    # --- campaigns and robots --------------------------------------------------------------
    def create_campaign(self, campaign_id: str, fleet: str, config: dict) -> None:
        with self._tx() as db:
            db.execute(
                "INSERT INTO campaigns VALUES (?, ?, ?, 'running', ?)",
                (campaign_id, fleet, self._clock(), json.dumps(config, sort_keys=True)),
            )

    def campaign(self, campaign_id: str) -> dict | None:
        rows = self._query("SELECT * FROM campaigns WHERE id=?", (campaign_id,))
        if not rows:
            return None
        cid, fleet, created, status, config = rows[0]
        return {"id": cid, "fleet": fleet, "created_at": created, "status": status,
                "config": json.loads(config)}  # fmt: skip

    def campaigns(self) -> list[dict]:
        ids = [r[0] for r in self._query("SELECT id FROM campaigns ORDER BY created_at, id")]
        return [c for c in (self.campaign(i) for i in ids) if c is not None]

    def next_campaign_id(self, day: str) -> str:
        """``c-<day>-NNNN``, one more than the day's highest."""
        rows = self._query("SELECT id FROM campaigns WHERE id LIKE ?", (f"c-{day}-%",))
        n = max((int(r[0].rsplit("-", 1)[1]) for r in rows), default=0)
        return f"c-{day}-{n + 1:04d}"

    def set_campaign_status(self, campaign_id: str, status: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE campaigns SET status=? WHERE id=?", (status, campaign_id))

    def add_robot(
        self,
        campaign_id: str,
        robot_id: str,
        nominal: RobotParams | None = None,
        truth: dict | None = None,
    ) -> None:
        with self._tx() as db:
            nom = _params_json(nominal) if nominal else None
            tru = json.dumps(truth) if truth is not None else None
            db.execute(
                "INSERT OR IGNORE INTO robots VALUES (?, ?, 'pending', '', ?, ?)",
                (campaign_id, robot_id, nom, tru),
            )

    def set_robot_status(
        self, campaign_id: str, robot_id: str, status: str, reason: str = ""
    ) -> None:
        with self._tx() as db:
            db.execute(
                "UPDATE robots SET status=?, reason=? WHERE campaign_id=? AND robot_id=?",
                (status, reason, campaign_id, robot_id),
            )

    def robots(self, campaign_id: str) -> list[dict]:
        rows = self._query(
            "SELECT robot_id, status, reason, nominal, truth FROM robots WHERE campaign_id=? "
            "ORDER BY robot_id",
            (campaign_id,),
        )
        return [
            {"robot_id": r[0], "status": r[1], "reason": r[2],
             "nominal": validate(json.loads(r[3])) if r[3] else None,
             "truth": json.loads(r[4]) if r[4] else None}
            for r in rows
        ]  # fmt: skip

    # --- runs ------------------------------------------------------------------------------
    def plan_run(
        self,
        run_id: str,
        campaign_id: str,
        robot_id: str,
        phase: str,
        procedure: str,
        direction: str,
        ordinal: int,
    ) -> None:
        """Record a run about to be requested (idempotent: a resumed campaign re-plans)."""
        with self._tx() as db:
            db.execute(
                "INSERT OR IGNORE INTO runs (run_id, campaign_id, robot_id, phase, procedure, "
                "direction, ordinal, status) VALUES (?, ?, ?, ?, ?, ?, ?, 'planned')",
                (run_id, campaign_id, robot_id, phase, procedure, direction, ordinal),
            )

    def start_run(self, run_id: str, params_version: int | None) -> None:
        with self._tx() as db:
            db.execute(
                "UPDATE runs SET status='running', attempt=attempt+1, started_at=?, "
                "params_version=?, reason='' WHERE run_id=? AND status!='completed'",
                (self._clock(), params_version, run_id),
            )

    def save_result_payload(self, run_id: str, result_payload: bytes) -> None:
        """Persist a result as it arrives (before anyone acts on it); status is unchanged."""
        with self._tx() as db:
            db.execute(
                "UPDATE runs SET result=? WHERE run_id=? AND status!='completed'",
                (result_payload, run_id),
            )

    def complete_run(self, run_id: str, result_payload: bytes) -> bool:
        """Store a run's result and mark it completed, once. False if it already was."""
        with self._tx() as db:
            cur = db.execute(
                "UPDATE runs SET status='completed', ended_at=?, result=?, reason='' "
                "WHERE run_id=? AND status!='completed'",
                (self._clock(), result_payload, run_id),
            )
            return cur.rowcount == 1

    def abort_run(
        self, run_id: str, reason: str, *, final: bool = False, skipped: bool = False
    ) -> None:
        """Mark a run aborted (to be retried), with ``final`` failed for good, with ``skipped``
        skipped (not needed or not possible: the reason says which)."""
        status = "skipped" if skipped else "failed" if final else "aborted"
        with self._tx() as db:
            db.execute(
                "UPDATE runs SET status=?, ended_at=?, reason=? WHERE run_id=? "
                "AND status!='completed'",
                (status, self._clock(), reason, run_id),
            )

    def run(self, run_id: str) -> RunRow | None:
        rows = self._query("SELECT * FROM runs WHERE run_id=?", (run_id,))
        return RunRow(*rows[0]) if rows else None

    def runs(
        self,
        campaign_id: str,
        robot_id: str | None = None,
        phase: str | None = None,
        status: str | None = None,
    ) -> list[RunRow]:
        sql, args = "SELECT * FROM runs WHERE campaign_id=?", [campaign_id]
        for col, val in (("robot_id", robot_id), ("phase", phase), ("status", status)):
            if val is not None:
                sql += f" AND {col}=?"
                args.append(val)
        sql += " ORDER BY robot_id, phase, procedure, ordinal, direction"
        return [RunRow(*r) for r in self._query(sql, args)]

    def now(self) -> float:
        """The store's clock (unix seconds): what its timestamps are taken from."""
        return self._clock()

    def add_event(self, run_id: str, payload: bytes) -> None:
        self.add_events([(run_id, payload, self._clock())])

    def add_events(self, events: Sequence[tuple[str, bytes, float]]) -> None:
        """Append ``(run_id, payload, received_at)`` events in one transaction, each run's in
        the order given after those it has (``seq`` counts a run's events in arrival order)."""
        if not events:
            return
        with self._tx() as db:
            next_seq: dict[str, int] = {}
            for run_id, payload, received_at in events:
                seq = next_seq.get(run_id)
                if seq is None:
                    sql = "SELECT COUNT(*) FROM events WHERE run_id=?"
                    (seq,) = db.execute(sql, (run_id,)).fetchone()
                db.execute(
                    "INSERT INTO events VALUES (?, ?, ?, ?)", (run_id, seq, received_at, payload)
                )
                next_seq[run_id] = seq + 1

    def events(self, run_id: str) -> list[bytes]:
        rows = self._query("SELECT payload FROM events WHERE run_id=? ORDER BY seq", (run_id,))
        return [r[0] for r in rows]

    # --- telemetry: what the recording is rebuilt from ----------------------------------------
    def put_telemetry(self, run_id: str, body: bytes) -> bool:
        """Keep a run's packed telemetry, replacing an earlier attempt's. Nothing is written
        (``False``) for a run the store does not know or a body over
        :data:`MAX_TELEMETRY_BYTES`: at most one bounded body per planned run."""
        if len(body) > MAX_TELEMETRY_BYTES:
            return False
        with self._tx() as db:
            if db.execute("SELECT 1 FROM runs WHERE run_id=?", (run_id,)).fetchone() is None:
                return False
            db.execute(
                "INSERT OR REPLACE INTO telemetry VALUES (?, ?, ?)",
                (run_id, self._clock(), bytes(body)),
            )
        return True

    def telemetry(self, run_id: str) -> bytes | None:
        """The run's packed telemetry (:meth:`put_telemetry`), if any."""
        rows = self._query("SELECT body FROM telemetry WHERE run_id=?", (run_id,))
        return rows[0][0] if rows else None

    # --- measurements ----------------------------------------------------------------------
    def add_measurement(
        self, run_id: str, robot_id: str, x_mm: float, y_mm: float, theta_deg: float, source: str
    ) -> None:
        """Store (or replace: an operator may correct a typo) a run's end-pose measurement."""
        with self._tx() as db:
            db.execute(
                "INSERT OR REPLACE INTO measurements VALUES (?, ?, ?, ?, ?, ?, ?)",
                (run_id, robot_id, x_mm, y_mm, theta_deg, source, self._clock()),
            )

    def measurement(self, run_id: str) -> dict | None:
        keys = ("x_mm", "y_mm", "theta_deg", "source")
        rows = self._query(f"SELECT {', '.join(keys)} FROM measurements WHERE run_id=?", (run_id,))
        return dict(zip(keys, rows[0], strict=True)) if rows else None

    # --- notes -----------------------------------------------------------------------------
    def put_note(self, campaign_id: str, robot_id: str, key: str, body: dict) -> None:
        """Store (or replace) one of a robot's notes (see the schema above)."""
        with self._tx() as db:
            db.execute(
                "INSERT OR REPLACE INTO notes VALUES (?, ?, ?, ?)",
                (campaign_id, robot_id, key, json.dumps(body, sort_keys=True)),
            )

    def notes(self, campaign_id: str, robot_id: str) -> dict[str, dict]:
        """A robot's notes by key."""
        sql = "SELECT key, body FROM notes WHERE campaign_id=? AND robot_id=?"
        return {k: json.loads(b) for k, b in self._query(sql, (campaign_id, robot_id))}

    # --- estimates -------------------------------------------------------------------------
    def put_estimate(self, campaign_id: str, robot_id: str, estimator: str, body: dict) -> None:
        with self._tx() as db:
            db.execute(
                "INSERT OR REPLACE INTO estimates VALUES (?, ?, ?, ?, ?)",
                (campaign_id, robot_id, estimator, self._clock(), json.dumps(body)),
            )

    def estimates(self, campaign_id: str, robot_id: str) -> dict[str, dict]:
        sql = "SELECT estimator, body FROM estimates WHERE campaign_id=? AND robot_id=?"
        return {name: json.loads(body) for name, body in self._query(sql, (campaign_id, robot_id))}

    # --- parameter versions ----------------------------------------------------------------
    def approve_params(
        self, fleet: str, robot_id: str, params: RobotParams, campaign_id: str = ""
    ) -> RobotParams:
        """Store ``params`` as the robot's next version (validated; version assigned here).

        Returns the stored set, whose ``version`` is one more than the highest stored.
        """
        with self._tx() as db:
            (top,) = db.execute(
                "SELECT COALESCE(MAX(version), 0) FROM params WHERE fleet=? AND robot_id=?",
                (fleet, robot_id),
            ).fetchone()
            stored = validate(
                {**msgspec.to_builtins(params), "version": max(top + 1, params.version)}
            )
            db.execute(
                "UPDATE params SET state='superseded' WHERE fleet=? AND robot_id=? "
                "AND state IN ('approved', 'in_force')",
                (fleet, robot_id),
            )
            db.execute(
                "INSERT INTO params VALUES (?, ?, ?, ?, ?, 'approved', ?)",
                (fleet, robot_id, stored.version, self._clock(), campaign_id, _params_json(stored)),
            )
        return stored

    def record_baseline_params(self, fleet: str, robot_id: str, params: RobotParams) -> None:
        """Remember what a robot reported in force when first seen (no new version)."""
        with self._tx() as db:
            db.execute(
                "INSERT OR IGNORE INTO params VALUES (?, ?, ?, ?, '', 'in_force', ?)",
                (fleet, robot_id, params.version, self._clock(), _params_json(params)),
            )

    def mark_in_force(self, fleet: str, robot_id: str, version: int) -> None:
        with self._tx() as db:
            db.execute(
                "UPDATE params SET state='in_force' WHERE fleet=? AND robot_id=? AND version=?",
                (fleet, robot_id, version),
            )

    def latest_params(self, fleet: str, robot_id: str) -> RobotParams | None:
        """The newest approved (or in-force) version: what ``params/<id>`` serves."""
        rows = self._query(
            "SELECT body FROM params WHERE fleet=? AND robot_id=? AND state IN "
            "('approved', 'in_force') ORDER BY version DESC LIMIT 1",
            (fleet, robot_id),
        )
        return validate(json.loads(rows[0][0])) if rows else None

    def params_history(self, fleet: str, robot_id: str) -> list[ParamsRow]:
        rows = self._query(
            "SELECT * FROM params WHERE fleet=? AND robot_id=? ORDER BY version", (fleet, robot_id)
        )
        return [ParamsRow(*r[:6], validate(json.loads(r[6]))) for r in rows]

    def param_robots(self, fleet: str) -> list[str]:
        sql = "SELECT DISTINCT robot_id FROM params WHERE fleet=? ORDER BY robot_id"
        return [r[0] for r in self._query(sql, (fleet,))]

    def rollback_params(self, fleet: str, robot_id: str) -> RobotParams:
        """Re-approve the version before the newest as a new version (provenance ``rollback``).

        Versions only grow, so an agent never has to decide whether an older number is newer;
        the rolled-back version is kept in the history, marked ``rolled_back``.

        Raises
        ------
        StoreError
            If the robot has fewer than two versions.
        """
        history = [r for r in self.params_history(fleet, robot_id) if r.state != "rolled_back"]
        if len(history) < 2:
            raise StoreError(f"{robot_id}: no earlier parameter version to roll back to")
        newest, previous = history[-1], history[-2]
        with self._tx() as db:
            db.execute(
                "UPDATE params SET state='rolled_back' WHERE fleet=? AND robot_id=? AND version=?",
                (fleet, robot_id, newest.version),
            )
        prov = msgspec.structs.replace(
            previous.params.provenance, source="rollback", estimator=f"v{previous.version}"
        )
        return self.approve_params(
            fleet, robot_id, msgspec.structs.replace(previous.params, provenance=prov)
        )
