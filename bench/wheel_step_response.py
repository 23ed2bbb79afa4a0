"""Step response of the onboard wheel-speed loops on the plant: the real WheelPidBank with the vehicle's gains
and feed-forward, closed through CAN (RPDO torques, SYNC, TPDO encoder velocity) around the PyBullet plant.

    .venv/bin/python bench/wheel_step_response.py [--write] [--try KP,KI ...]

One MX-1 stands at P1 of the small warehouse, facing east along the south aisle, with no order. Once it
is IDLE, the bench stands in for the motion layer's output: the motion group still runs (asking for
standstill), then the bench overwrites its four wheel setpoints with a step, the same value on all four
wheels (straight ahead), and a planned acceleration of zero (an ideal step has no finite acceleration for
the inertia feed-forward); the rolling-resistance feed-forward acts as in the computer. Steps 0 -> 5 -> 0
and 0 -> 10 -> 0 rad/s, each held 1 s, bare and carrying the factsheet's maximum load (picked through the
onboard load handler and the lift firmware, so the load cell tells the feed-forward the mass).

The measured speed is the drives' TPDO velocity as the wheel loop reads it (what the PID sees), sampled
after every wheel loop; times count from the motion tick that writes the step, so they include the
5 ms until the wheel loop takes it up and the encoder's TPDO latency. --try runs the same steps with other
kp, ki (this bench's WheelPidBank only) and compares them. --write replaces the
wheel-step-response section of BENCHMARKS.md; the figure goes to docs/figures/wheel_step_response.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: benches run headless
import matplotlib.pyplot as plt
import numpy as np

from hil.scenario import load_scenario
from hil.sil_bench import AgvRig, SilBench
from interfaces import rates
from interfaces.can.lift import LiftState
from onboard.factsheet import MAX_LOAD_KG
from onboard.pid import PidGains, WheelPidBank
from onboard.supervisor import Mode
from onboard.vehicle_computer import WHEEL_PID_GAINS, OnboardComputer
from tools.benchmarks_md import write_section
from tools.step_response import StepMetrics, step_metrics

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "figures" / "wheel_step_response.png"
SCENARIO_YAML = """\
scenario:
  name: wheel_step_response
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 120
  agvs:
    - {serial: agv1, start_node: P1}
"""
STEPS_RAD_S = (5.0, 10.0)
PAYLOADS_KG = (0.0, MAX_LOAD_KG)
HOLD_S = 1.0  # each level is held this long: several settling times of a loop closed near 27 rad/s
SETTLE_BEFORE_S = 0.5  # standing still between boot (or the pick) and the first step
BOOT_LIMIT_S = 10.0
WHEEL_LOOP_US = rates.RATES["wheel_loop"].period_us
MOTION_US = rates.RATES["motion"].period_us
TICK_US = 1000  # the lockstep tick: run_until(t + tick) runs every group due at t
CHATTER_WINDOW_S = 0.05  # slower than this is the response, faster is chatter
WHEELS = ("FL", "FR", "RL", "RR")


class StepCommand:
    """The motion group's output with a step in place of the twist: the real motion group runs first (the
    vehicle is IDLE, so it asks for standstill), then the step replaces its wheel setpoints."""

    def __init__(self, computer: OnboardComputer) -> None:
        self._computer = computer
        self._motion: Callable[[int], None] = computer._tasks["motion"]
        self.wheel_rad_s: float | None = None  # None: the motion layer's own output
        computer._tasks["motion"] = self._run  # computer.run() times it as the motion group

    def _run(self, now_us: int) -> None:
        self._motion(now_us)
        if self.wheel_rad_s is not None:
            self._computer._wheel_setpoints = np.full(4, self.wheel_rad_s)
            self._computer._wheel_accel_setpoints = np.zeros(4)


@dataclass
class Record:
    """One level change and what followed, sampled after every wheel loop."""
    payload_kg: float
    initial_rad_s: float
    setpoint_rad_s: float
    time_s: np.ndarray  # from the motion tick that wrote the new setpoint
    setpoint: np.ndarray  # the computer's setpoints (FL), rad/s
    measured: np.ndarray  # (n, 4): the drives' TPDO velocity as the wheel loop read it, rad/s
    truth: np.ndarray  # (n, 4): the plant's wheel speeds, rad/s
    torque_nm: float  # the largest |torque| a drive applied in the record

    def metrics(self, wheel: int, truth: bool = False) -> StepMetrics:
        values = (self.truth if truth else self.measured)[:, wheel]
        return step_metrics(self.time_s, values, self.initial_rad_s, self.setpoint_rad_s)


def _run_to(bench: SilBench, end_us: int) -> None:
    bench.scheduler.run_until(end_us)


def _boot(bench: SilBench, rig: AgvRig) -> None:
    computer = rig.computer
    while computer.supervisor.mode is not Mode.IDLE:
        if bench.clock.now_us() > BOOT_LIMIT_S * 1e6:
            raise RuntimeError(f"agv1 did not boot within {BOOT_LIMIT_S} s (mode {computer.supervisor.mode})")
        _run_to(bench, bench.clock.now_us() + 10 * TICK_US)


def _pick(bench: SilBench, rig: AgvRig, mass_kg: float) -> None:
    """Put a load over the standing vehicle and let the onboard load handler pick it, as an order's pick
    action would: LIFT_COMMAND -> lift firmware -> the plant's chassis mass -> LIFT_STATUS's load cell."""
    lift = rig.computer.lift
    if lift is None:
        raise RuntimeError("the vehicle has no lift")
    body = rig.firmware.body
    bench.plant.place_load(body.x_m, body.y_m, mass_kg)
    lift.begin("bench-pick", "pick", "P1", bench.clock.now_us())
    limit_us = bench.clock.now_us() + 5_000_000
    while not (lift.status is not None and lift.status.state is LiftState.RAISED
               and lift.load_kg(bench.clock.now_us()) is not None):
        if bench.clock.now_us() > limit_us:
            raise RuntimeError(f"the lift did not pick the load (status {lift.status})")
        _run_to(bench, bench.clock.now_us() + 10 * TICK_US)
    if abs(body.payload_kg - mass_kg) > 1e-9:
        raise RuntimeError(f"the chassis carries {body.payload_kg} kg, not {mass_kg}")


def _next_motion_tick(now_us: int) -> int:
    return -(-now_us // MOTION_US) * MOTION_US


def _hold(bench: SilBench, rig: AgvRig, command: StepCommand, level_rad_s: float, initial_rad_s: float,
          payload_kg: float) -> Record:
    """Set the next motion tick's setpoint to `level_rad_s` and sample HOLD_S of the response."""
    start_us = _next_motion_tick(bench.clock.now_us())
    _run_to(bench, start_us)  # everything before the tick that writes the step
    command.wheel_rad_s = level_rad_s
    computer, ports = rig.computer, rig.firmware.body.wheels
    times, setpoints, measured, truth = [], [], [], []
    torque = 0.0
    for t_us in range(start_us, start_us + round(HOLD_S * 1e6) + 1, WHEEL_LOOP_US):
        _run_to(bench, t_us + TICK_US)
        times.append((t_us - start_us) / 1e6)
        setpoints.append(computer.wheel_setpoints_rad_s[0])
        measured.append(computer.master.wheel_speeds_rad_s())
        truth.append([p.speed_rad_s for p in ports])
        torque = max(torque, *(abs(p.motor_torque_nm) for p in ports))
    return Record(payload_kg, initial_rad_s, level_rad_s, np.array(times), np.array(setpoints),
                  np.array(measured), np.array(truth), torque)


def run_payload(payload_kg: float, tmp: Path, gains: PidGains = WHEEL_PID_GAINS) -> list[Record]:
    """Boot, pick the payload (if any), then the steps of STEPS_RAD_S up and down again."""
    scenario_path = tmp / "wheel_step_response.yaml"
    scenario_path.write_text(SCENARIO_YAML, encoding="utf-8")
    db_path = tmp / f"fleet_{payload_kg:g}_{gains.kp:g}_{gains.ki:g}.sqlite"
    bench = SilBench(load_scenario(scenario_path), db_path=db_path)
    try:
        rig = bench.rig("agv1")
        if gains != rig.computer.config.wheel_pid:
            rig.computer.wheel_pid = WheelPidBank(gains)  # a tuning candidate, on this bench only
        command = StepCommand(rig.computer)
        _boot(bench, rig)
        if payload_kg > 0.0:
            _pick(bench, rig, payload_kg)
        _run_to(bench, bench.clock.now_us() + round(SETTLE_BEFORE_S * 1e6))
        records = []
        for level in STEPS_RAD_S:
            records.append(_hold(bench, rig, command, level, 0.0, payload_kg))
            records.append(_hold(bench, rig, command, 0.0, level, payload_kg))
        if rig.computer.supervisor.mode is not Mode.IDLE or bench.plant.collisions:
            raise RuntimeError(f"the run was disturbed: mode {rig.computer.supervisor.mode}, "
                               f"collisions {bench.plant.collisions}")
        return records
    finally:
        bench.close()


@dataclass(frozen=True)
class Worst:
    """The worst of the four wheels for each metric; None: some wheel never got there."""
    rise_s: float | None
    overshoot_percent: float
    settling_s: float | None
    steady_state_error: float  # the largest in magnitude, signed

    @staticmethod
    def of(record: Record, truth: bool = False) -> Worst:
        ms = [record.metrics(i, truth) for i in range(4)]
        rises = [m.rise_time_s for m in ms]
        settles = [m.settling_time_s for m in ms]
        return Worst(None if None in rises else max(r for r in rises if r is not None),
                     max(m.overshoot_percent for m in ms),
                     None if None in settles else max(s for s in settles if s is not None),
                     max((m.steady_state_error for m in ms), key=abs))


def _ms(value_s: float | None) -> str:
    return "never" if value_s is None else f"{1e3 * value_s:.0f}"


def _slowest(values_s: list[float | None]) -> str:
    return "never" if None in values_s else _ms(max(v for v in values_s if v is not None))


def _label(r: Record) -> str:
    return f"{r.initial_rad_s:g} -> {r.setpoint_rad_s:g} rad/s"


def _gains(g: PidGains) -> str:
    return f"kp {g.kp:g}, ki {g.ki:g}"


def chatter_rad_s(records: list[Record]) -> float:
    """RMS of the plant's true wheel speed about its 50 ms moving mean over the second half of each bare step
    up, worst wheel: the chatter that measurement quantisation (one encoder count in 5 ms is 0.077 rad/s)
    times kp drives; the moving mean takes out what is left of the settling itself."""
    window = round(CHATTER_WINDOW_S * 1e6 / WHEEL_LOOP_US)
    kernel = np.ones(window) / window
    worst = 0.0
    for r in records:
        if r.payload_kg == 0.0 and r.initial_rad_s == 0.0:
            for speed in r.truth[r.time_s >= HOLD_S / 2].T:
                fast = speed - np.convolve(speed, kernel, mode="same")
                worst = max(worst, float(np.sqrt(np.mean(fast[window:-window] ** 2))))
    return worst


def table(records: list[Record]) -> str:
    g = WHEEL_PID_GAINS
    lines = [
        f"Gains (`WHEEL_PID_GAINS`): kp {g.kp:g} Nm s/rad, ki {g.ki:g} Nm/rad, kd {g.kd:g}, viscous feed-forward "
        f"{g.feedforward_gain:g} Nm s/rad, output limit ±{g.output_limit:g} Nm; plus the rolling-resistance "
        "feed-forward (decision 30). Worst of the four wheels; times from the motion tick that writes the step, "
        "on the speed the loop measures (TPDO velocity, 5 ms samples); in brackets the plant's true wheel speed.",
        "",
        "| payload | step | rise 10-90 % (ms) | overshoot (%) | settling 2 % (ms) | steady-state error (rad/s) "
        "| peak torque (Nm) |",
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in records:
        m, t = Worst.of(r), Worst.of(r, truth=True)
        lines.append(f"| {r.payload_kg:g} kg | {_label(r)} | {_ms(m.rise_s)} ({_ms(t.rise_s)}) "
                     f"| {m.overshoot_percent:.1f} ({t.overshoot_percent:.1f}) "
                     f"| {_ms(m.settling_s)} ({_ms(t.settling_s)}) "
                     f"| {m.steady_state_error:+.3f} ({t.steady_state_error:+.3f}) | {r.torque_nm:.1f} |")
    return "\n".join(lines)


def candidates_table(runs: dict[PidGains, list[Record]]) -> str:
    """Tuning candidates side by side (every step of the main table, measured speed): kp and ki only."""
    lines = [
        "Tuning candidates (only kp and ki differ; the same steps on the same bench):",
        "",
        "| gains | worst overshoot (%) | worst settling, 0 kg (ms) | worst settling, "
        f"{MAX_LOAD_KG:g} kg (ms) | slowest rise 0 -> {max(STEPS_RAD_S):g}, {MAX_LOAD_KG:g} kg (ms) "
        "| chatter, 0 kg (rad/s RMS) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for gains, records in runs.items():
        worst = [(r, Worst.of(r)) for r in records]
        bare = [w.settling_s for r, w in worst if r.payload_kg == 0.0]
        loaded = [w.settling_s for r, w in worst if r.payload_kg > 0.0]
        rise = [w.rise_s for r, w in worst if r.payload_kg > 0.0 and r.setpoint_rad_s == max(STEPS_RAD_S)]
        vehicle = " (the vehicle's)" if gains == WHEEL_PID_GAINS else ""
        lines.append(f"| {_gains(gains)}{vehicle} | {max(w.overshoot_percent for _, w in worst):.1f} "
                     f"| {_slowest(bare)} | {_slowest(loaded)} | {_slowest(rise)} | {chatter_rad_s(records):.3f} |")
    return "\n".join(lines)


def figure(records: list[Record], path: Path) -> None:
    ups = [r for r in records if r.initial_rad_s == 0.0]
    payloads = sorted({r.payload_kg for r in ups})
    fig, axes = plt.subplots(len(payloads), len(STEPS_RAD_S), figsize=(12, 4.2 * len(payloads)), squeeze=False,
                             sharex=True)
    for row, payload in enumerate(payloads):
        for col, level in enumerate(STEPS_RAD_S):
            ax = axes[row][col]
            up = next(r for r in ups if r.payload_kg == payload and r.setpoint_rad_s == level)
            down = next(r for r in records if r.payload_kg == payload and r.initial_rad_s == level)
            t = np.concatenate([up.time_s, up.time_s[-1] + down.time_s[1:]])
            sp = np.concatenate([up.setpoint, down.setpoint[1:]])
            ax.step(1e3 * t, sp, where="post", color="black", linewidth=1.5, label="setpoint")
            for i, name in enumerate(WHEELS):
                y = np.concatenate([up.measured[:, i], down.measured[1:, i]])
                m = up.metrics(i)
                rise = "-" if m.rise_time_s is None else f"{1e3 * m.rise_time_s:.0f}"
                settle = "-" if m.settling_time_s is None else f"{1e3 * m.settling_time_s:.0f}"
                ax.plot(1e3 * t, y, linewidth=1.0,
                        label=f"{name}: rise {rise} ms, OS {m.overshoot_percent:.1f} %, settle {settle} ms, "
                              f"e_ss {m.steady_state_error:+.3f}")
            band = 0.02 * level
            ax.axhspan(level - band, level + band, xmax=0.5, color="grey", alpha=0.2, linewidth=0)
            ax.set_xlim(0, 2e3 * HOLD_S)
            ax.set_title(f"0 -> {level:g} -> 0 rad/s, payload {payload:g} kg")
            ax.set_ylabel("wheel speed (rad/s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="center right")
            if row == len(payloads) - 1:
                ax.set_xlabel("time from the step (ms)")
    fig.suptitle("MX-1 wheel-speed loops, SIL with CAN in the loop (metrics of the step up; grey: 2 % band)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _candidate(text: str) -> PidGains:
    try:
        kp, ki = (float(v) for v in text.split(","))
        return dataclasses.replace(WHEEL_PID_GAINS, kp=kp, ki=ki)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected KP,KI (two numbers), got {text!r}: {exc}") from exc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="replace the section of BENCHMARKS.md")
    parser.add_argument("--try", dest="candidates", type=_candidate, nargs="*", default=[], metavar="KP,KI",
                        help="also run these kp, ki (other terms: the vehicle's) and compare them in a second table")
    args = parser.parse_args()
    runs: dict[PidGains, list[Record]] = {}
    with tempfile.TemporaryDirectory(prefix="agv-step-") as tmp:
        for gains in [WHEEL_PID_GAINS, *args.candidates]:
            if gains not in runs:
                runs[gains] = [r for payload in PAYLOADS_KG for r in run_payload(payload, Path(tmp), gains)]
    records = runs[WHEEL_PID_GAINS]
    tries = " ".join(f"{g.kp:g},{g.ki:g}" for g in args.candidates)
    command = "bench/wheel_step_response.py --write" + (f" --try {tries}" if tries else "")
    parts = [
        f"Command: `.venv/bin/python {command}` (one MX-1 at rest at P1 of the small warehouse, lockstep SIL "
        "with CAN in the loop; the bench writes a step into all four wheel setpoints at a motion tick, straight "
        f"ahead, and holds each level {HOLD_S:g} s; {MAX_LOAD_KG:g} kg is the factsheet's maximum load).",
        table(records),
    ]
    if len(runs) > 1:
        parts.append(candidates_table(runs))
    parts.append("Figure: `docs/figures/wheel_step_response.png` (setpoint and the four measured wheel speeds, "
                 "the vehicle's gains).")
    body = "\n\n".join(parts)
    print(body)
    figure(records, FIGURE)
    print(f"figure {FIGURE}")
    if args.write:
        print(f"updated {write_section('wheel-step-response', 'Wheel-speed step response', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
