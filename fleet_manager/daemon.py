"""The real-time fleet manager daemon: FleetManager on the wall clock, Zenoh queryables for tasks.

Queries arrive on Zenoh's threads; they are queued and answered by the loop thread, so FleetManager and
its SQLite store are only ever touched by one thread.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml
import zenoh

from fleet_manager.config import FleetConfig, fleet_config_from_fields
from fleet_manager.manager import FleetManager
from fleet_manager.task_store import TaskState, TaskStore
from interfaces.config_loading import ConfigError, Fields, load_yaml_file
from interfaces.layout import load_layout
from interfaces.transport import QueryHandler, WallClock
from interfaces.zenoh_transport import ZenohTransport, check_endpoint, open_session

log = logging.getLogger(__name__)

SUBMIT_KEY = "agv/fleet/tasks/submit"
TASKS_KEY = "agv/fleet/tasks"
VEHICLES_KEY = "agv/fleet/vehicles"
STATIONS_KEY = "agv/fleet/stations"  # broken stations or machines: empty payload lists, an object sets
PROGRESS_LOG_PERIOD_S = 10.0
_MAX_QUERY_WAIT_S = 0.1  # longest the loop waits for a query before looking at the stop event again


@dataclass
class DaemonConfig:
    layout_path: Path
    db_path: Path
    listen: list[str]
    connect: list[str]
    rate_hz: float = 10.0
    fleet: FleetConfig = field(default_factory=FleetConfig)


_DAEMON_FIELDS = {"layout_path", "db_path", "listen", "connect", "rate_hz"}


def _endpoints(section: Mapping[str, Any], f: Fields, key: str) -> list[str]:
    """A list of tcp/<host>:<port> strings; `section` is the raw mapping `f` views (Fields reads no
    lists of scalars)."""
    value = section.get(key, [])
    if not isinstance(value, list):
        raise f.error(key, "a list of endpoints tcp/<host>:<port>", value)
    out: list[str] = []
    for i, item in enumerate(value):
        where = f"{f.path}.{key}[{i}]"
        if not isinstance(item, str):
            raise ConfigError(f.source, where, "an endpoint string tcp/<host>:<port>", item)
        try:
            out.append(check_endpoint(item))
        except ValueError:
            raise ConfigError(f.source, where, "an endpoint tcp/<host>:<port>", item) from None
    return out


def load_daemon_config(path: Path) -> DaemonConfig:
    """Read a daemon YAML file: `daemon:` (paths relative to the file's folder, endpoints, rate) and
    an optional `fleet:` section (FleetConfig fields)."""
    path = Path(path)
    root = load_yaml_file(path)
    root.reject_unknown({"daemon", "fleet"})
    d = root.mapping("daemon")
    d.reject_unknown(_DAEMON_FIELDS)
    section: Mapping[str, Any] = yaml.safe_load(path.read_text(encoding="utf-8"))["daemon"]
    base = path.resolve().parent
    layout_path = (base / d.string("layout_path")).resolve()
    if not layout_path.is_file():
        expected = f"an existing layout file (resolved to {layout_path})"
        raise d.error("layout_path", expected, d.string("layout_path"))
    db_path = (base / d.string("db_path")).resolve()
    listen = _endpoints(section, d, "listen")
    connect = _endpoints(section, d, "connect")
    if not listen and not connect:
        raise d.error("listen", "at least one endpoint under listen or connect (tcp/<host>:<port>)", [])
    return DaemonConfig(
        layout_path=layout_path,
        db_path=db_path,
        listen=listen,
        connect=connect,
        rate_hz=d.positive("rate_hz", 10.0),
        fleet=fleet_config_from_fields(root.mapping("fleet", {})),
    )


# -------------------------------------------------------------------------------------------------
# requests


def _error(message: str) -> bytes:
    return json.dumps({"error": message}).encode("utf-8")


def _submit(manager: FleetManager, payload: bytes) -> bytes:
    try:
        request = json.loads(payload.decode("utf-8")) if payload else None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return _error(f"request is not JSON: {exc}")
    if not isinstance(request, dict):
        return _error('request must be a JSON object {"from": node, "to": node, "task_id": optional, '
                      '"hazardous": optional}')
    from_node, to_node, task_id = request.get("from"), request.get("to"), request.get("task_id")
    hazardous = request.get("hazardous", False)
    if not isinstance(from_node, str) or not isinstance(to_node, str):
        return _error('request needs "from" and "to" node ids (strings)')
    if task_id is not None and not isinstance(task_id, str):
        return _error('"task_id" must be a string when given')
    if not isinstance(hazardous, bool):
        return _error('"hazardous" must be true or false when given')
    try:
        task = manager.submit_task(from_node, to_node, task_id, hazardous=hazardous)
    except ValueError as exc:
        return _error(str(exc))
    return json.dumps({"task_id": task.task_id, "state": str(task.state)}).encode("utf-8")


def _stations(manager: FleetManager, payload: bytes) -> bytes:
    if payload:
        try:
            request = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            return _error(f"request is not JSON: {exc}")
        usage = 'request must be a JSON object {"node": id, "broken": true or false, "reason": optional text}'
        if not isinstance(request, dict):
            return _error(usage)
        node, broken, reason = request.get("node"), request.get("broken"), request.get("reason", "")
        if not isinstance(node, str) or not isinstance(broken, bool) or not isinstance(reason, str):
            return _error(usage)
        try:
            manager.set_broken(node, broken, reason)
        except ValueError as exc:
            return _error(str(exc))
    return json.dumps({"broken": manager.broken_nodes()}).encode("utf-8")


def query_handler(manager: FleetManager) -> QueryHandler:
    """The daemon's answers, as a plain (key, payload) -> reply function (called on the loop thread)."""

    def handle(key: str, payload: bytes) -> bytes:
        if key == SUBMIT_KEY:
            return _submit(manager, payload)
        if key == TASKS_KEY:
            return json.dumps([t.to_dict() for t in manager.tasks()]).encode("utf-8")
        if key == VEHICLES_KEY:
            return json.dumps([{**v.to_dict(), "traffic": manager.traffic_view(v.serial_number)}
                               for v in manager.vehicles()]).encode("utf-8")
        if key == STATIONS_KEY:
            return _stations(manager, payload)
        return _error(f"unknown request key {key!r}")

    return handle


def _answer(handle: QueryHandler, key: str, query: zenoh.Query) -> None:
    try:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(key, handle(key, payload))
    except Exception:  # one bad request must not stop the fleet
        log.exception("request on %s failed", key)
        query.reply_err(_error("internal error, see the daemon log"))
    finally:
        query.drop()  # type: ignore[no-untyped-call]  # the zenoh stub has no return type


# -------------------------------------------------------------------------------------------------
# the loop


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT and SIGTERM set `stop` (signal handlers can only be set from the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _log_progress(manager: FleetManager) -> None:
    counts = dict.fromkeys((str(s) for s in TaskState), 0)
    for task in manager.tasks():
        counts[str(task.state)] += 1
    vehicles = manager.vehicles()
    idle = sum(v.is_idle for v in vehicles)
    log.info(
        "tasks %s; vehicles %d (%d idle); %s",
        " ".join(f"{k}={v}" for k, v in counts.items()),
        len(vehicles),
        idle,
        " ".join(f"{k}={v}" for k, v in manager.stats.items()),
    )


_Requests = queue.Queue[tuple[str, zenoh.Query]]


def _loop(manager: FleetManager, requests: _Requests, stop: threading.Event, rate_hz: float) -> None:
    handle = query_handler(manager)
    period_s = 1.0 / rate_hz
    next_step_s = time.monotonic()
    next_log_s = next_step_s + PROGRESS_LOG_PERIOD_S
    while not stop.is_set():
        now_s = time.monotonic()
        if now_s >= next_step_s:
            manager.step()
            # An overrun starts the schedule afresh instead of stepping in a burst to catch up.
            next_step_s = max(next_step_s + period_s, now_s)
        if now_s >= next_log_s:
            _log_progress(manager)
            next_log_s = now_s + PROGRESS_LOG_PERIOD_S
        wait_s = min(max(next_step_s - time.monotonic(), 0.0), _MAX_QUERY_WAIT_S)
        try:
            key, query = requests.get(timeout=wait_s)
        except queue.Empty:
            continue
        _answer(handle, key, query)


def run_daemon(config: DaemonConfig, stop: threading.Event | None = None) -> None:
    """Run until `stop` is set (or SIGINT/SIGTERM when called on the main thread)."""
    stop = stop if stop is not None else threading.Event()
    layout = load_layout(config.layout_path)
    requests: _Requests = queue.Queue()
    session = open_session(listen=config.listen, connect=config.connect)
    queryables: list[zenoh.Queryable[None]] = []
    manager: FleetManager | None = None
    transport = ZenohTransport(session)
    try:
        store = TaskStore(config.db_path)
        try:
            manager = FleetManager(layout, store, transport, WallClock(), config.fleet)
        except BaseException:
            store.close()
            raise
        for key in (SUBMIT_KEY, TASKS_KEY, VEHICLES_KEY, STATIONS_KEY):
            queryables.append(session.declare_queryable(key, _enqueue(requests, key)))
        log.info(
            "fleet manager up: layout %s, %d task(s) in %s, listen %s, connect %s, %.1f Hz",
            layout.name,
            len(manager.tasks()),
            config.db_path,
            config.listen,
            config.connect,
            config.rate_hz,
        )
        with stop_on_signals(stop):
            _loop(manager, requests, stop, config.rate_hz)
        _log_progress(manager)
    finally:
        for queryable in queryables:
            queryable.undeclare()  # type: ignore[no-untyped-call]  # the zenoh stub has no return type
        while not requests.empty():  # queries that came in as the loop ended
            _, query = requests.get_nowait()
            query.reply_err(_error("fleet manager is stopping"))
            query.drop()  # type: ignore[no-untyped-call]  # the zenoh stub has no return type
        if manager is not None:
            manager.close()
        transport.close()  # the orders still queued on its sender thread go out, then the session closes
        log.info("fleet manager stopped")


def _enqueue(requests: _Requests, key: str) -> Callable[[zenoh.Query], None]:
    def on_query(query: zenoh.Query) -> None:
        requests.put((key, query))

    return on_query


# -------------------------------------------------------------------------------------------------
# clients


def _matching(querier: zenoh.Querier) -> bool:
    status: object = querier.matching_status
    # zenoh-python returns a MatchingStatus object (always truthy) although its stub says bool.
    return bool(getattr(status, "matching", status))


def _request(
    endpoint: str, key: str, payload: bytes | None, timeout_s: float, session: zenoh.Session | None = None
) -> Any:
    """One query to the daemon reached through `endpoint` (or through `session`, already connected to it, which
    is left open: a program sending many requests saves a session set-up, up to 0.5 s, per request); its JSON
    reply."""
    deadline_s = time.monotonic() + timeout_s
    own = session is None
    if session is None:
        session = open_session(connect=[check_endpoint(endpoint)])
    try:
        # Waiting for the queryable to be known first means the one query sent is really delivered:
        # a retried submit could otherwise add the task twice.
        querier = session.declare_querier(key)
        try:
            while not _matching(querier):
                if time.monotonic() >= deadline_s:
                    raise TimeoutError(
                        f"no fleet manager answers {key} at {endpoint} (none appeared within {timeout_s} s)"
                    )
                time.sleep(0.01)
        finally:
            querier.undeclare()  # type: ignore[no-untyped-call]  # the zenoh stub has no return type
        remaining_s = max(deadline_s - time.monotonic(), 0.1)
        for reply in session.get(key, payload=payload, timeout=remaining_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            if reply.err is not None:
                detail = reply.err.payload.to_string()
                raise RuntimeError(f"fleet manager at {endpoint} failed {key}: {detail}")
        raise TimeoutError(f"fleet manager at {endpoint} did not answer {key} within {timeout_s} s")
    finally:
        if own:
            session.close()  # type: ignore[no-untyped-call]  # the zenoh stub has no return type


def submit_task_remote(
    endpoint: str,
    from_node: str,
    to_node: str,
    timeout_s: float = 5.0,
    task_id: str | None = None,
    session: zenoh.Session | None = None,
    hazardous: bool = False,
) -> dict[str, Any]:
    """Submit a task (a hazardous one keeps the fleet's separation while carried); returns {"task_id",
    "state"}, or {"error"} when the daemon refused it."""
    request: dict[str, Any] = {"from": from_node, "to": to_node}
    if task_id is not None:
        request["task_id"] = task_id
    if hazardous:
        request["hazardous"] = True
    reply = _request(endpoint, SUBMIT_KEY, json.dumps(request).encode("utf-8"), timeout_s, session)
    if not isinstance(reply, dict):
        raise RuntimeError(f"fleet manager at {endpoint}: unexpected reply {reply!r}")
    return reply


def list_tasks_remote(
    endpoint: str, timeout_s: float = 5.0, session: zenoh.Session | None = None
) -> list[dict[str, Any]]:
    reply = _request(endpoint, TASKS_KEY, None, timeout_s, session)
    if not isinstance(reply, list):
        raise RuntimeError(f"fleet manager at {endpoint}: unexpected reply {reply!r}")
    return reply


def list_vehicles_remote(
    endpoint: str, timeout_s: float = 5.0, session: zenoh.Session | None = None
) -> list[dict[str, Any]]:
    reply = _request(endpoint, VEHICLES_KEY, None, timeout_s, session)
    if not isinstance(reply, list):
        raise RuntimeError(f"fleet manager at {endpoint}: unexpected reply {reply!r}")
    return reply


def stations_remote(
    endpoint: str,
    node: str | None = None,
    broken: bool | None = None,
    reason: str = "",
    timeout_s: float = 5.0,
    session: zenoh.Session | None = None,
) -> dict[str, Any]:
    """Mark `node` broken or repaired (both given), or only read; returns {"broken": {node: reason}} or
    {"error"}."""
    if (node is None) != (broken is None):
        raise ValueError("give both node and broken, or neither")
    payload = None
    if node is not None:
        payload = json.dumps({"node": node, "broken": broken, "reason": reason}).encode("utf-8")
    reply = _request(endpoint, STATIONS_KEY, payload, timeout_s, session)
    if not isinstance(reply, dict):
        raise RuntimeError(f"fleet manager at {endpoint}: unexpected reply {reply!r}")
    return reply


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="agv-stack VDA 5050 fleet manager daemon")
    parser.add_argument("config", type=Path, help="daemon YAML file (see fleet_manager/fleet.example.yaml)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = load_daemon_config(args.config)
    except ConfigError as exc:
        parser.exit(2, f"{exc}\n")
    run_daemon(config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
