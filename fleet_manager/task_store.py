"""Durable task records in SQLite.

WAL journal with synchronous=NORMAL: every mutation is one committed transaction, so a daemon killed
with SIGKILL at any instant loses no task and never sees a task go back to an earlier state (a power
cut may lose the last commits; WAL still keeps the file consistent).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 2
# Each step from version n to n + 1 (a file of an older fleet manager is migrated in place, once):
_MIGRATIONS = {
    1: ("ALTER TABLE tasks ADD COLUMN hazardous INTEGER NOT NULL DEFAULT 0",),  # issue 6: hazardous loads
}

_SCHEMA = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
    task_id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL UNIQUE,
    from_node TEXT NOT NULL,
    to_node TEXT NOT NULL,
    state TEXT NOT NULL,
    created_us INTEGER NOT NULL,
    vehicle TEXT,
    order_id TEXT,
    assigned_us INTEGER,
    done_us INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_error TEXT,
    hazardous INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS broken_nodes (
    node_id TEXT PRIMARY KEY,
    reason TEXT NOT NULL,
    since_us INTEGER NOT NULL
);
"""

_COLUMNS = (
    "task_id, seq, from_node, to_node, state, created_us, vehicle, order_id, assigned_us, done_us,"
    " attempts, last_error, hazardous"
)


class TaskState(StrEnum):
    PENDING = "PENDING"
    ASSIGNED = "ASSIGNED"
    DONE = "DONE"
    FAILED = "FAILED"


@dataclass
class TaskRecord:
    task_id: str
    seq: int
    from_node: str
    to_node: str
    state: TaskState
    created_us: int
    vehicle: str | None
    order_id: str | None
    assigned_us: int | None
    done_us: int | None
    attempts: int  # failed attempts so far; the next order is f"{task_id}-{attempts}"
    last_error: str | None
    hazardous: bool = False  # its vehicle keeps the configured separation from every other while it carries it

    def to_dict(self) -> dict[str, Any]:
        return {
            "task_id": self.task_id,
            "seq": self.seq,
            "from_node": self.from_node,
            "to_node": self.to_node,
            "state": str(self.state),
            "created_us": self.created_us,
            "vehicle": self.vehicle,
            "order_id": self.order_id,
            "assigned_us": self.assigned_us,
            "done_us": self.done_us,
            "attempts": self.attempts,
            "last_error": self.last_error,
            "hazardous": self.hazardous,
        }


class TaskTransitionError(ValueError):
    """A state change the task's present state does not allow (e.g. finishing a task twice)."""


class TaskStore:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Autocommit mode: transactions are opened explicitly so each mutation is exactly one commit.
        # check_same_thread off: the owner may build the store on one thread and run it on another;
        # it is still used by one thread at a time.
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise RuntimeError(f"task store {self.path}: cannot switch to WAL journal mode (got {mode!r})")
        self._db.execute("PRAGMA synchronous=NORMAL")
        with self._transaction() as db:
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            row = db.execute("SELECT version FROM schema_version").fetchone()
            if row is None:
                db.execute("INSERT INTO schema_version (version) VALUES (?)", (SCHEMA_VERSION,))
            elif row[0] > SCHEMA_VERSION or row[0] not in (*_MIGRATIONS, SCHEMA_VERSION):
                raise RuntimeError(
                    f"task store {self.path}: schema version {row[0]},"
                    f" this fleet manager reads versions 1 to {SCHEMA_VERSION}"
                )
            else:
                # In the same transaction as the schema check: a crash mid-migration leaves the old file.
                for version in range(row[0], SCHEMA_VERSION):
                    for statement in _MIGRATIONS[version]:
                        db.execute(statement)
                db.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))
            db.execute("INSERT OR IGNORE INTO counters (name, value) VALUES ('task', 0)")

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def journal_mode(self) -> str:
        return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    def add(self, from_node: str, to_node: str, created_us: int, task_id: str | None = None,
            hazardous: bool = False) -> TaskRecord:
        with self._transaction() as db:
            seq = db.execute("SELECT value FROM counters WHERE name = 'task'").fetchone()[0] + 1
            if task_id is None:
                # Counter-based ids repeat from run to run; skip any an explicit id already took.
                n = seq
                while db.execute("SELECT 1 FROM tasks WHERE task_id = ?", (f"T{n:04d}",)).fetchone():
                    n += 1
                task_id = f"T{n:04d}"
            elif not task_id:
                raise ValueError("task id must be a non-empty string")
            elif db.execute("SELECT 1 FROM tasks WHERE task_id = ?", (task_id,)).fetchone():
                raise ValueError(f"task id {task_id!r} already exists")
            db.execute("UPDATE counters SET value = ? WHERE name = 'task'", (seq,))
            db.execute(
                "INSERT INTO tasks (task_id, seq, from_node, to_node, state, created_us, attempts, hazardous)"
                " VALUES (?, ?, ?, ?, ?, ?, 0, ?)",
                (task_id, seq, from_node, to_node, str(TaskState.PENDING), created_us, int(hazardous)),
            )
        return self._require(task_id)

    def get(self, task_id: str) -> TaskRecord | None:
        row = self._db.execute(f"SELECT {_COLUMNS} FROM tasks WHERE task_id = ?", (task_id,)).fetchone()
        return None if row is None else _record(row)

    def all(self) -> list[TaskRecord]:
        return [_record(r) for r in self._db.execute(f"SELECT {_COLUMNS} FROM tasks ORDER BY seq")]

    def pending(self) -> list[TaskRecord]:
        return self.in_state(TaskState.PENDING)

    def in_state(self, state: TaskState) -> list[TaskRecord]:
        rows = self._db.execute(f"SELECT {_COLUMNS} FROM tasks WHERE state = ? ORDER BY seq", (str(state),))
        return [_record(r) for r in rows]

    def assign(self, task_id: str, vehicle: str, order_id: str, now_us: int) -> TaskRecord:
        self._update(
            task_id,
            {TaskState.PENDING},
            "state = ?, vehicle = ?, order_id = ?, assigned_us = ?",
            (str(TaskState.ASSIGNED), vehicle, order_id, now_us),
        )
        return self._require(task_id)

    def finish(self, task_id: str, now_us: int) -> TaskRecord:
        self._update(task_id, {TaskState.ASSIGNED}, "state = ?, done_us = ?", (str(TaskState.DONE), now_us))
        return self._require(task_id)

    def fail(self, task_id: str, reason: str, now_us: int) -> TaskRecord:
        """Give the task up. Failing an assigned task counts that attempt."""
        # SET expressions read the row as it was, so the CASE sees the state before this change.
        self._update(
            task_id,
            {TaskState.PENDING, TaskState.ASSIGNED},
            "attempts = attempts + CASE WHEN state = ? THEN 1 ELSE 0 END,"
            " state = ?, done_us = ?, last_error = ?",
            (str(TaskState.ASSIGNED), str(TaskState.FAILED), now_us, reason),
        )
        return self._require(task_id)

    def requeue(self, task_id: str, reason: str) -> TaskRecord:
        """Back to PENDING after a failed attempt; the next order gets a new id."""
        self._update(
            task_id,
            {TaskState.ASSIGNED},
            "state = ?, vehicle = NULL, order_id = NULL, assigned_us = NULL,"
            " attempts = attempts + 1, last_error = ?",
            (str(TaskState.PENDING), reason),
        )
        return self._require(task_id)

    def set_broken(self, node_id: str, reason: str, now_us: int) -> None:
        """A station or machine (the node a task picks or drops at) out of service until `clear_broken`.

        Stored with the tasks so that a restarted daemon does not send work to a station still broken."""
        with self._transaction() as db:
            db.execute(
                "INSERT INTO broken_nodes (node_id, reason, since_us) VALUES (?, ?, ?)"
                " ON CONFLICT (node_id) DO UPDATE SET reason = excluded.reason",
                (node_id, reason, now_us),
            )

    def clear_broken(self, node_id: str) -> bool:
        """Back in service; False when it was not marked broken."""
        with self._transaction() as db:
            return db.execute("DELETE FROM broken_nodes WHERE node_id = ?", (node_id,)).rowcount > 0

    def broken(self) -> dict[str, tuple[str, int]]:
        """node id -> (reason, since when), in node id order."""
        rows = self._db.execute("SELECT node_id, reason, since_us FROM broken_nodes ORDER BY node_id")
        return {r[0]: (r[1], r[2]) for r in rows}

    def close(self) -> None:
        self._db.close()

    def _require(self, task_id: str) -> TaskRecord:
        task = self.get(task_id)
        if task is None:
            raise KeyError(f"no task {task_id!r} in {self.path}")
        return task

    def _update(
        self, task_id: str, allowed: set[TaskState], assignments: str, values: tuple[object, ...]
    ) -> None:
        with self._transaction() as db:
            row = db.execute("SELECT state FROM tasks WHERE task_id = ?", (task_id,)).fetchone()
            if row is None:
                raise KeyError(f"no task {task_id!r} in {self.path}")
            if TaskState(row[0]) not in allowed:
                wanted = " or ".join(sorted(str(s) for s in allowed))
                raise TaskTransitionError(f"task {task_id} is {row[0]}, this change needs it {wanted}")
            db.execute(f"UPDATE tasks SET {assignments} WHERE task_id = ?", (*values, task_id))


def _record(row: tuple[Any, ...]) -> TaskRecord:
    return TaskRecord(
        task_id=row[0],
        seq=row[1],
        from_node=row[2],
        to_node=row[3],
        state=TaskState(row[4]),
        created_us=row[5],
        vehicle=row[6],
        order_id=row[7],
        assigned_us=row[8],
        done_us=row[9],
        attempts=row[10],
        last_error=row[11],
        hazardous=bool(row[12]),
    )
