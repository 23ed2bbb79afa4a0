"""Real-time pacing: the rate groups of `RATE_GROUPS` run on the wall clock (time.monotonic_ns) instead
of the lockstep bench's simulated clock.

Each group is released at absolute instants start + k * period, so lateness never accumulates into
drift. The scheduler sleeps until `spin_us` before the earliest release, then spins on the clock for the
rest (time.sleep alone wakes 50-100 us late on Linux: the timer slack plus the wake-up); `spin_us=0`
sleeps only. Groups due at the same instant run in table order, as in lockstep. A group that is still
late by a whole period or more either skips the missed releases but the latest, which runs at once
(control loops: `catch_up=False`; the grid goes on, no burst), or runs them all, in time order with the
other groups, up to `max_backlog` periods (a plant, whose simulated time must keep up with the wall clock).

Per group the scheduler keeps the lateness of each start against its release, the skipped releases,
and the execution time and period statistics of `onboard/timing.py` (`GroupTimer`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import gc
import json
import logging
import os
import resource
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import can
import zenoh

from fleet_manager.daemon import stop_on_signals  # one SIGINT/SIGTERM handling for every process
from interfaces.rates import RateGroup
from interfaces.zenoh_transport import session_config
from onboard.timing import GroupTimer, LogHistogram

log = logging.getLogger(__name__)

DEFAULT_SPIN_US = 200  # spin this long before a release (bench/realtime_bench.py measures 0 against this)
PLANT_PHASE_US = 0  # the plant's grid on the host's whole seconds
ONBOARD_PHASE_US = 5000  # onboard half an IMU period later: each 10 ms IMU sample is in before estimation
MAX_SLEEP_SLICE_NS = 100_000_000  # the longest single sleep: the slowest group's period
BEFORE_FIRST_LEAD_NS = 1_000_000  # `before_first` runs this long before the first release
SINGLE_THREAD_POOLS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")  # set_realtime_priority
LATE_START_NS = 1_000_000  # a start this late (the period-error goal), or any run over its deadline, is a stall
STALLS_KEPT = 50  # the largest stalls listed in the summary (all are counted)
GC_PAUSES_KEPT = 4096  # recent collections kept to match against stalls (a stall is matched as it ends)
SCHEDSTAT = "/proc/thread-self/schedstat"  # on-CPU ns, runqueue-wait ns, timeslices (Linux, CONFIG_SCHED_INFO)
TaskTime = Literal["release", "now"]  # what a task is told the time is: its release instant or the clock


class RealtimeClock:
    """Microseconds since the run's start on time.monotonic_ns; UTC from the system clock (`Clock`)."""

    def __init__(self, start_ns: int | None = None) -> None:
        self.start_ns = time.monotonic_ns() if start_ns is None else start_ns

    @classmethod
    def aligned(cls, phase_us: int = 0, lead_s: float = 0.0) -> RealtimeClock:
        """A clock whose zero is the next whole second of CLOCK_MONOTONIC, plus `phase_us`, at least `lead_s`
        from now (the time until then reads negative; a scheduler's first release is at zero).

        Zero at a release: device firmware counts its periods from time zero and would catch up on every
        period it missed in a burst of frames. On a whole second: CLOCK_MONOTONIC is one clock for every
        process of a host, so processes started at any time share one grid of release instants, at a
        chosen phase to each other; the plant's IMU sample, sent at a 10 ms instant of its grid, reaches an
        onboard process released `phase_us` later well before its estimation runs instead of racing it
        (docs/decisions.md)."""
        now = time.monotonic_ns()
        earliest = now + round(lead_s * 1e9)
        start = earliest - earliest % 1_000_000_000 + phase_us * 1000
        while start < earliest:
            start += 1_000_000_000
        return cls(start)

    def now_ns(self) -> int:
        return time.monotonic_ns() - self.start_ns

    def now_us(self) -> int:
        return (time.monotonic_ns() - self.start_ns) // 1000

    def now_s(self) -> float:
        return (time.monotonic_ns() - self.start_ns) / 1e9

    def utc(self) -> dt.datetime:
        return dt.datetime.now(dt.UTC)


class SendTimeGate(can.BusABC):
    """A simulated plant's firmware view of its bus: each frame is handed over at the first firmware tick
    whose simulated instant is at or after the frame's send time (its timestamp: the sender's on
    `agv_tcp` with `timestamps="sender"`, the kernel's arrival on SocketCAN), not at whatever tick happens
    to read it.

    The plant's simulated time is the wall clock's grid, but a plant that ran late catches up by running
    the missed ticks back to back: without the gate the first of them took every frame queued meanwhile,
    so two SYNCs 5 ms apart on the wire were latched in one simulated tick. The drive then measured its
    velocity over no time (reported as 0 while the wheel turned at 2.5 rad/s), the wheel loop answered
    with full torque, and the wheels slipped and oscillated (docs/decisions.md). With the gate the
    drives see the onboard's SYNC and RPDO timing as it was sent, as real drives would; frames keep
    their order. Sending is passed through."""

    def __init__(self, bus: can.BusABC, clock: RealtimeClock | None = None) -> None:
        self.bus = bus
        self._held: can.Message | None = None
        self._due_s = -float("inf")
        self._start_wall_s = 0.0
        self.frames_held = 0  # frames that had arrived before their send instant's tick ran (the plant was late)
        if clock is not None:
            self.set_clock(clock)
        super().__init__(channel=getattr(bus, "channel_info", "gated"))

    def set_clock(self, clock: RealtimeClock) -> None:
        """The clock whose microseconds `advance` is given; its zero in time.time() seconds, the frames'
        timestamps' clock (one host: the two clocks' offset is taken once)."""
        self._start_wall_s = time.time() - (time.monotonic_ns() - clock.start_ns) / 1e9

    def advance(self, now_us: int) -> None:
        """The tick about to run is simulated instant `now_us`: frames sent up to then are due."""
        self._due_s = self._start_wall_s + now_us / 1e6

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._held
        if msg is None:
            msg = self.bus.recv(0.0)
            if msg is None:
                return None, False
        if msg.timestamp > self._due_s:
            if self._held is None:
                self.frames_held += 1
            self._held = msg  # and every later frame behind it: order is kept
            return None, False
        self._held = None
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()
        super().shutdown()


class GcPauses:
    """Every garbage collection of this process, timed (gc.callbacks): per generation a histogram, and the
    recent pauses (their clock interval) to match against stalls. A collection runs in whichever thread
    allocated past the threshold, holding the GIL: a Zenoh callback's collection stalls the main thread too."""

    def __init__(self) -> None:
        self.by_generation = [LogHistogram() for _ in range(3)]
        self.recent: deque[tuple[int, int]] = deque(maxlen=GC_PAUSES_KEPT)  # (start, end) time.monotonic_ns
        self._start_ns = 0
        self._installed = False

    def install(self) -> None:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True

    def uninstall(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._callback)
            self._installed = False

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        now = time.monotonic_ns()
        if phase == "start":
            self._start_ns = now
            return
        self.by_generation[min(info.get("generation", 2), 2)].record(now - self._start_ns)
        self.recent.append((self._start_ns, now))

    def overlap_ns(self, start_ns: int, end_ns: int) -> int:
        """Collection time within [start_ns, end_ns] (time.monotonic_ns)."""
        total = 0
        for a, b in reversed(self.recent):
            if b < start_ns:
                break
            total += max(0, min(b, end_ns) - max(a, start_ns))
        return total

    def summary(self) -> dict[str, Any]:
        return {f"gen{g}": {"count": h.count, "p50_us": round(h.percentile(50) / 1e3, 1),
                            "p99_us": round(h.percentile(99) / 1e3, 1), "max_us": round(h.max / 1e3, 1)}
                for g, h in enumerate(self.by_generation)}


class ThreadSchedStat:
    """This thread's on-CPU time and its runqueue wait (runnable, another task had the CPU), ns, from
    /proc/thread-self/schedstat (zeros where the kernel does not report them), and its page faults. Open
    it in the thread it measures (thread-self is resolved at the open)."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open(SCHEDSTAT, os.O_RDONLY)
        except OSError:
            self._fd = None

    def read_ns(self) -> tuple[int, int, int]:
        """(on-CPU ns, runqueue-wait ns, page faults) so far; the faults from getrusage (minor and major)."""
        usage = resource.getrusage(resource.RUSAGE_THREAD)
        faults = usage.ru_minflt + usage.ru_majflt
        if self._fd is None:
            return 0, 0, faults
        try:
            fields = os.pread(self._fd, 96, 0).split()
            return int(fields[0]), int(fields[1]), faults
        except (OSError, IndexError, ValueError):
            return 0, 0, faults

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class Stall:
    """A start LATE_START_NS late or a run over its deadline, and what the thread did meanwhile."""

    t_s: float  # the release's time on the run's clock
    group: str
    kind: str  # "late start" (the first group of a release instant woke late) or "overrun"
    excess_ms: float  # lateness, or execution time over the deadline
    running_ms: float  # the thread ran (its own code, a collection included)
    runqueue_wait_ms: float  # the thread was runnable while another task had the CPU (this host's)
    gc_ms: float  # a garbage collection held the GIL (in this thread or another)
    backlog_ms: float = 0.0  # late start: earlier releases' groups still ran at this release
    page_faults: int = 0  # the thread's page faults meanwhile (a fault on a page the host took back is slow)

    @property
    def cause(self) -> str:
        """What explains at least half of the excess, in this order: "backlog" (a late start behind earlier
        groups that ran past its release: their runs are the stall), "gc", "runqueue", "compute" (the code
        itself ran long); else "unexplained" (neither running nor runnable nor collecting: the hypervisor's
        steal, a page fault, a blocking call, the GIL held by another thread)."""
        half = 0.5 * self.excess_ms
        if self.backlog_ms >= half:
            return "backlog"
        if self.gc_ms >= half:
            return "gc"
        if self.runqueue_wait_ms >= half:
            return "runqueue"
        if self.kind == "overrun" and self.running_ms - self.gc_ms >= half:
            return "compute"
        return "unexplained"


def steal_ticks() -> int:
    """The host's steal time so far (all CPUs, USER_HZ ticks; /proc/stat), 0 where not reported."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[8]) if len(fields) > 8 else 0
    except (OSError, ValueError):
        return 0


@dataclass
class _Group:
    group: RateGroup
    period_ns: int
    tasks: list[Callable[[int], None]] = field(default_factory=list)
    next_release_ns: int = 0
    lateness_ns: LogHistogram = field(default_factory=LogHistogram)
    skipped: int = 0
    timer: GroupTimer | None = None

    def run_all(self, now_us: int) -> None:
        for task in self.tasks:
            task(now_us)


class RealtimeScheduler:
    """`add` as LockstepScheduler's; `run` paces the groups that have tasks until `duration_s` or `stop`."""

    def __init__(self, groups: Sequence[RateGroup], clock: RealtimeClock | None = None, *,
                 spin_us: int = DEFAULT_SPIN_US, catch_up: bool = False, max_backlog: int = 50,
                 task_time: TaskTime = "now") -> None:
        self.clock = clock or RealtimeClock()
        self.spin_ns = spin_us * 1000
        self.catch_up = catch_up
        self.max_backlog = max_backlog
        self.task_time = task_time
        self._groups = {g.name: _Group(g, g.period_us * 1000) for g in groups}
        self._order = [g.name for g in groups]
        self.loops = 0
        self.spin_ns_total = 0
        self.sleep_ns_total = 0
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self.gc_pauses = GcPauses()
        self.stalls: list[Stall] = []  # the largest STALLS_KEPT
        self.stall_counts = {"backlog": 0, "gc": 0, "runqueue": 0, "compute": 0, "unexplained": 0}
        self.steal_s = 0.0
        self._schedstat: ThreadSchedStat | None = None
        self._woke_stat = (0, 0, 0)  # the thread's schedstat as it went to wait for the release
        self._wait_from_ns = 0  # ... and when (the run's clock): before it, the thread ran earlier releases' groups
        self._first_of_instant = False

    def add(self, group: str, node: str, task: Callable[[int], None]) -> None:
        if group not in self._groups:
            raise KeyError(f"no rate group {group!r} in the table")
        self._groups[group].tasks.append(task)

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None,
            before_first: Callable[[], None] | None = None) -> str:
        """Run from the clock's present (or its zero, if later) until `duration_s` of its time or `stop`;
        returns why it ended. `before_first` runs just before the first release (e.g. to drop what a bus
        queued while the process was starting)."""
        stop = stop or threading.Event()
        active = [self._groups[name] for name in self._order if self._groups[name].tasks]
        if not active:
            raise RuntimeError("no tasks to schedule")
        clock = self.clock
        first_ns = clock.now_ns()
        for g in active:
            g.timer = g.timer or GroupTimer(g.group)
            # On the groups' common grid (multiples of each period from the clock's start): groups due at
            # the same instant really are released together.
            # The first release is at zero or after (a clock made with a lead reads negative until then).
            g.next_release_ns = max(0, -(-first_ns // g.period_ns) * g.period_ns)
        end_ns = None if duration_s is None else max(first_ns, 0) + round(duration_s * 1e9)  # from the first release
        if before_first is not None:
            first_release_ns = min(g.next_release_ns for g in active)
            self._wait_until(clock.start_ns + first_release_ns - BEFORE_FIRST_LEAD_NS, stop)
            before_first()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        steal0 = steal_ticks()
        self._schedstat = schedstat = ThreadSchedStat()
        self.gc_pauses.install()
        ended = "duration"
        try:
            while True:
                if stop.is_set():
                    ended = "stopped"
                    break
                release_ns = min(g.next_release_ns for g in active)
                if end_ns is not None and release_ns >= end_ns:
                    break
                self._woke_stat = schedstat.read_ns()  # from here: the wait and the wake-up
                self._wait_from_ns = time.monotonic_ns() - clock.start_ns
                self._wait_until(clock.start_ns + release_ns, stop)
                if stop.is_set():
                    ended = "stopped"
                    break
                self.loops += 1
                self._first_of_instant = True
                # Releases are taken in time order, groups of one instant in table order: a plant catching
                # up interleaves its firmware and physics steps as they would have run.
                for g in active:
                    if g.next_release_ns == release_ns:
                        self._run_group(g)
        finally:
            self.cpu_s += time.process_time() - cpu0
            self.wall_s += time.perf_counter() - wall0
            self.steal_s += (steal_ticks() - steal0) / os.sysconf("SC_CLK_TCK")
            self.gc_pauses.uninstall()
            schedstat.close()
        return ended

    def _run_group(self, g: _Group) -> None:
        timer = g.timer
        assert timer is not None
        release_ns = g.next_release_ns
        start_ns = time.monotonic_ns() - self.clock.start_ns
        late_ns = start_ns - release_ns
        g.lateness_ns.record(late_ns)
        schedstat = self._schedstat
        stat0 = schedstat.read_ns() if schedstat is not None else (0, 0, 0)
        # A later group of the instant starts late by the earlier groups' runs: those are judged as overruns.
        if late_ns >= LATE_START_NS and self._first_of_instant:
            # The part of the lateness before the wait began is earlier groups running past this release
            # (a backlog); the rest is the wait and the wake-up, whose cause the thread's counters tell.
            backlog_ns = min(max(self._wait_from_ns - release_ns, 0), late_ns)
            self._stall(g, release_ns, "late start", late_ns, max(release_ns, self._wait_from_ns), start_ns,
                        self._woke_stat, stat0, backlog_ns)
        self._first_of_instant = False
        t_us = release_ns // 1000 if self.task_time == "release" else start_ns // 1000
        timer.run(g.run_all, t_us)
        g.next_release_ns += g.period_ns
        after_ns = time.monotonic_ns() - self.clock.start_ns
        over_ns = after_ns - start_ns - timer.deadline_ns
        if over_ns > 0 and schedstat is not None:
            self._stall(g, release_ns, "overrun", over_ns, start_ns, after_ns, stat0, schedstat.read_ns())
        behind = (after_ns - g.next_release_ns) // g.period_ns + 1  # releases already past, this one included
        if behind <= 0:
            return
        if self.catch_up and behind < self.max_backlog:
            return  # the next release is due at once: the loop runs it (a plant's time must keep up)
        # Skip all but the latest release already past: that one runs at once, late, and the grid goes on
        # (no drift, no burst; a control loop is better served by one late cycle than by a missing one).
        g.skipped += behind - 1
        g.next_release_ns += (behind - 1) * g.period_ns

    def _stall(self, g: _Group, release_ns: int, kind: str, excess_ns: int, from_ns: int, to_ns: int,
               stat0: tuple[int, int, int], stat1: tuple[int, int, int], backlog_ns: int = 0) -> None:
        base = self.clock.start_ns
        gc_ns = self.gc_pauses.overlap_ns(base + from_ns, base + to_ns)
        stall = Stall(round(release_ns / 1e9, 3), g.group.name, kind, round(excess_ns / 1e6, 2),
                      round(max(stat1[0] - stat0[0], 0) / 1e6, 2), round(max(stat1[1] - stat0[1], 0) / 1e6, 2),
                      round(gc_ns / 1e6, 2), round(backlog_ns / 1e6, 2), max(stat1[2] - stat0[2], 0))
        self.stall_counts[stall.cause] += 1
        self.stalls.append(stall)
        if len(self.stalls) > STALLS_KEPT:
            self.stalls.remove(min(self.stalls, key=lambda st: st.excess_ms))

    def _wait_until(self, deadline_ns: int, stop: threading.Event) -> None:
        mono = time.monotonic_ns
        now = mono()
        remaining = deadline_ns - now
        if remaining <= 0:
            return
        sleep_ns = remaining - self.spin_ns
        if sleep_ns > 0:
            self.sleep_ns_total += sleep_ns
            # time.sleep resumes after a signal handler (PEP 475): long waits (the start) go in slices that
            # look at `stop` in between, so that Ctrl-C is not held up.
            while sleep_ns > MAX_SLEEP_SLICE_NS and not stop.is_set():
                time.sleep(MAX_SLEEP_SLICE_NS / 1e9)
                sleep_ns = deadline_ns - self.spin_ns - mono()
            if stop.is_set():
                return
            if sleep_ns > 0:
                time.sleep(sleep_ns / 1e9)
        spin_start = mono()
        while mono() < deadline_ns:
            pass
        self.spin_ns_total += max(mono() - spin_start, 0)

    def summary(self) -> dict[str, Any]:
        groups: dict[str, Any] = {}
        for name in self._order:
            g = self._groups[name]
            if not g.tasks or g.timer is None:
                continue
            late = g.lateness_ns
            groups[name] = {
                "releases_run": late.count, "skipped_releases": g.skipped,
                "lateness_p50_us": round(late.percentile(50) / 1000, 2),
                "lateness_p99_us": round(late.percentile(99) / 1000, 2),
                "lateness_p999_us": round(late.percentile(99.9) / 1000, 2),
                "lateness_max_us": round(late.max / 1000, 2),
                **g.timer.summary(),
            }
        return {
            "spin_us": self.spin_ns // 1000, "catch_up": self.catch_up, "task_time": self.task_time,
            "wall_s": round(self.wall_s, 3), "cpu_s": round(self.cpu_s, 3),
            "cpu_percent": round(100 * self.cpu_s / self.wall_s, 1) if self.wall_s else 0.0,
            "spin_percent": round(100 * self.spin_ns_total / 1e9 / self.wall_s, 2) if self.wall_s else 0.0,
            "loops": self.loops, "groups": groups,
            "stalls": {"late_start_ms": LATE_START_NS / 1e6, "by_cause": dict(self.stall_counts),
                       "host_steal_s": round(self.steal_s, 2), "gc_pauses": self.gc_pauses.summary(),
                       "largest": [{**dataclasses.asdict(st), "cause": st.cause}
                                   for st in sorted(self.stalls, key=lambda st: -st.excess_ms)]},
        }


def set_realtime_priority(priority: int) -> str:
    """Put this process under SCHED_FIFO at `priority` (1-99; needs CAP_SYS_NICE): it then preempts every
    normal process at each release. Returns what was done, for the summary; a refusal is reported, not
    raised (the run goes on at normal priority)."""
    if priority <= 0:
        return "normal (SCHED_OTHER)"
    # Threads made from here on inherit SCHED_FIFO. A BLAS or OpenMP pool loaded later (scipy's OpenBLAS)
    # would get worker threads that busy-wait after each call: at this priority they held a core against
    # the plant and the CAN hub, whose ticks then slipped by fractions of a millisecond, and that timing
    # noise set the wheels oscillating at standstill (docs/decisions.md). Control-sized matrices gain
    # nothing from them: one thread each, as real-time processes are usually configured.
    for name in SINGLE_THREAD_POOLS:
        os.environ.setdefault(name, "1")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        log.warning("SCHED_FIFO %d refused (%s): running at normal priority", priority, exc)
        return f"normal (SCHED_FIFO {priority} refused: {exc})"
    return f"SCHED_FIFO {priority}"


CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")  # the kernel's PM QoS request for the CPUs' wake-up latency
_cpu_latency_requests: list[int] = []  # open requests (file descriptors): a request lasts while its file is open


def hold_cpu_wakeup_latency(max_us: int | None, device: Path = CPU_DMA_LATENCY) -> str:
    """Ask the kernel (PM QoS) to keep every CPU able to wake within `max_us`, for the rest of this process:
    cpuidle then picks no idle state slower than that (0: poll, never halt). This is what cyclictest does by
    default, and what real-time hosts are set up with: a halted CPU (here a halted vCPU of a VM) wakes up
    late and with cold caches. Costs power: an idle CPU spins. None: leave the idle states alone. Returns
    what was done, for the summary; a refusal is reported, not raised (the run goes on without it)."""
    if max_us is None:
        return "not requested"
    if max_us < 0:
        raise ValueError(f"CPU wake-up latency must be >= 0 us, got {max_us}")
    fd: int | None = None
    try:
        fd = os.open(device, os.O_WRONLY)
        os.write(fd, struct.pack("=i", max_us))  # the binary form: a 32-bit int in microseconds
    except OSError as exc:
        if fd is not None:
            os.close(fd)
        log.warning("CPU wake-up latency %d us refused (%s): the idle states stay as they are", max_us, exc)
        return f"not held ({device}: {exc.strerror})"
    _cpu_latency_requests.append(fd)
    return f"{max_us} us ({device} held)"


def write_summary(path: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """A real-time process's run summary as JSON at `path` (the bench and `agv profile` read it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1), encoding="utf-8")
    return summary


def freeze_heap() -> None:
    """Collect once and move every object made so far (modules, the built stack) out of the collector's
    generations (gc.freeze): a full collection during the run then walks only what the run allocates."""
    gc.collect()
    gc.freeze()


def open_realtime_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                          timestamping: bool = True) -> zenoh.Session:
    """A plain Zenoh session (interfaces/zenoh_transport.py's config); with `timestamping` every sample it
    publishes carries the publisher's HLC time, from which a subscriber on the same host measures latency."""
    conf = session_config(listen, connect, mode)
    if timestamping:
        conf.insert_json5("timestamping/enabled", "true")
    return zenoh.open(conf)


def run_router(listen: Sequence[str], connect: Sequence[str] = (), stop: threading.Event | None = None,
               on_ready: Callable[[], None] | None = None) -> None:
    """A Zenoh router (a Python session in router mode, no zenohd): sessions on other hosts connect to it and
    it routes between them. Runs until `stop` or SIGINT/SIGTERM."""
    stop = stop or threading.Event()
    session = zenoh.open(session_config(listen, connect, mode="router"))
    try:
        log.info("zenoh router %s up: listen %s, connect %s", session.info.zid(), list(listen), list(connect))
        if on_ready is not None:
            on_ready()
        with stop_on_signals(stop):
            while not stop.wait(0.2):
                pass
    finally:
        session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
        log.info("zenoh router stopped")
