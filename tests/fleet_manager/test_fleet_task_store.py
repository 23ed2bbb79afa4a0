"""TaskStore: SQLite (WAL) task records that survive a restart."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from fleet_manager.task_store import TaskState, TaskStore, TaskTransitionError


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "fleet" / "tasks.sqlite"


def test_add_assign_finish_requeue(db_path: Path) -> None:
    store = TaskStore(db_path)
    try:
        t1 = store.add("A1", "C3", created_us=10)
        t2 = store.add("B1", "B3", created_us=20)
        assert (t1.task_id, t1.seq, t1.state, t1.attempts) == ("T0001", 1, TaskState.PENDING, 0)
        assert (t2.task_id, t2.seq) == ("T0002", 2)
        assert [t.task_id for t in store.pending()] == ["T0001", "T0002"]

        assigned = store.assign("T0001", "agv1", "T0001-0", now_us=30)
        assert (assigned.state, assigned.vehicle, assigned.order_id, assigned.assigned_us) == (
            TaskState.ASSIGNED,
            "agv1",
            "T0001-0",
            30,
        )
        assert [t.task_id for t in store.pending()] == ["T0002"]

        done = store.finish("T0001", now_us=40)
        assert (done.state, done.done_us) == (TaskState.DONE, 40)
        with pytest.raises(TaskTransitionError, match="T0001 is DONE"):
            store.finish("T0001", now_us=41)  # never done twice

        store.assign("T0002", "agv2", "T0002-0", now_us=50)
        back = store.requeue("T0002", "connection broken")
        assert (back.state, back.attempts, back.vehicle, back.order_id, back.last_error) == (
            TaskState.PENDING,
            1,
            None,
            None,
            "connection broken",
        )
        store.assign("T0002", "agv1", "T0002-1", now_us=60)
        failed = store.fail("T0002", "action failed", now_us=70)
        assert (failed.state, failed.attempts, failed.done_us, failed.last_error) == (
            TaskState.FAILED,
            2,
            70,
            "action failed",
        )
        assert store.get("T9999") is None
    finally:
        store.close()


def test_explicit_ids_and_duplicates(db_path: Path) -> None:
    store = TaskStore(db_path)
    try:
        store.add("A1", "A2", 0, task_id="T0002")
        with pytest.raises(ValueError, match="already exists"):
            store.add("A1", "A2", 0, task_id="T0002")
        # the counter skips an id an explicit task took
        assert store.add("A1", "A2", 0).task_id == "T0003"
        assert [t.seq for t in store.all()] == [1, 2]
    finally:
        store.close()


def test_reopen_gives_same_records_and_ids_continue(db_path: Path) -> None:
    store = TaskStore(db_path)
    store.add("A1", "C3", 1)
    store.add("B1", "B3", 2)
    store.assign("T0002", "agv1", "T0002-0", 3)
    before = store.all()
    store.close()

    reopened = TaskStore(db_path)
    try:
        assert reopened.all() == before
        assert reopened.get("T0002") == before[1]
        assert reopened.add("C1", "A1", 4).task_id == "T0003"
        assert [t.task_id for t in reopened.in_state(TaskState.ASSIGNED)] == ["T0002"]
    finally:
        reopened.close()


def test_wal_mode_and_schema_version(db_path: Path) -> None:
    store = TaskStore(db_path)
    try:
        assert store.journal_mode() == "wal"
        store.add("A1", "A2", 0)
        # a second connection (another process would see the same) reads the committed row at once
        other = sqlite3.connect(db_path)
        try:
            assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            assert other.execute("SELECT task_id, state FROM tasks").fetchall() == [("T0001", "PENDING")]
            assert other.execute("SELECT version FROM schema_version").fetchall() == [(2,)]
        finally:
            other.close()
    finally:
        store.close()


def test_unknown_schema_version_is_refused(db_path: Path) -> None:
    TaskStore(db_path).close()
    db = sqlite3.connect(db_path)
    db.execute("UPDATE schema_version SET version = 99")
    db.commit()
    db.close()
    with pytest.raises(RuntimeError, match="schema version 99"):
        TaskStore(db_path)


def test_broken_nodes_are_stored_and_cleared(db_path: Path) -> None:
    store = TaskStore(db_path)
    store.set_broken("C3", "conveyor jammed", 10)
    store.set_broken("C3", "still jammed", 20)  # a second mark updates the reason, keeps since when
    store.set_broken("A1", "machine down", 30)
    store.close()
    reopened = TaskStore(db_path)
    try:
        assert reopened.broken() == {"A1": ("machine down", 30), "C3": ("still jammed", 10)}
        assert reopened.clear_broken("C3") is True
        assert reopened.clear_broken("C3") is False
        assert reopened.broken() == {"A1": ("machine down", 30)}
    finally:
        reopened.close()


def test_a_version_1_file_is_migrated_in_place_and_its_tasks_read_as_not_hazardous(db_path: Path) -> None:
    # The schema of the fleet manager before hazardous loads (version 1), with one task in it.
    db_path.parent.mkdir(parents=True, exist_ok=True)
    db = sqlite3.connect(db_path)
    db.executescript("""
        CREATE TABLE schema_version (version INTEGER NOT NULL);
        INSERT INTO schema_version (version) VALUES (1);
        CREATE TABLE counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
        INSERT INTO counters (name, value) VALUES ('task', 1);
        CREATE TABLE tasks (task_id TEXT PRIMARY KEY, seq INTEGER NOT NULL UNIQUE, from_node TEXT NOT NULL,
            to_node TEXT NOT NULL, state TEXT NOT NULL, created_us INTEGER NOT NULL, vehicle TEXT, order_id TEXT,
            assigned_us INTEGER, done_us INTEGER, attempts INTEGER NOT NULL DEFAULT 0, last_error TEXT);
        INSERT INTO tasks (task_id, seq, from_node, to_node, state, created_us, vehicle, order_id, assigned_us)
            VALUES ('T0001', 1, 'A1', 'B2', 'ASSIGNED', 5, 'agv1', 'T0001-0', 7);
    """)
    db.close()
    store = TaskStore(db_path)
    try:
        (old,) = store.all()
        assert (old.task_id, old.state, old.vehicle, old.hazardous) == ("T0001", TaskState.ASSIGNED, "agv1", False)
        new = store.add("C1", "C3", 9, hazardous=True)
        assert (new.task_id, new.hazardous) == ("T0002", True)
    finally:
        store.close()
    store = TaskStore(db_path)  # opened again: already version 2, nothing to migrate
    try:
        assert [(t.task_id, t.hazardous) for t in store.all()] == [("T0001", False), ("T0002", True)]
    finally:
        store.close()
    db = sqlite3.connect(db_path)
    assert db.execute("SELECT version FROM schema_version").fetchall() == [(2,)]
    db.close()
