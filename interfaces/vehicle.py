"""The vehicle description shared by the plant (as the truth) and onboard (as its nominal model).

Sign conventions (REP 103, as ros2_controllers): body frame x forward, y left, z up; yaw
counter-clockwise positive. Wheel order everywhere is FL, FR, RL, RR (`WHEEL_NAMES`). A positive wheel
speed drives that wheel's contact point forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from interfaces.config_loading import Fields, load_yaml_file

WHEEL_NAMES: tuple[str, str, str, str] = ("front_left", "front_right", "rear_left", "rear_right")

DEFAULT_VEHICLE_FILE = Path(__file__).with_name("data") / "vehicle_mx1.yaml"


@dataclass(frozen=True)
class ChassisSpec:
    length_m: float
    width_m: float
    height_m: float
    mass_kg: float


@dataclass(frozen=True)
class WheelSpec:
    radius_m: float
    half_wheelbase_m: float  # lx: centre to the front (and rear) axle
    half_track_m: float  # ly: centre to the wheel contact, laterally
    inertia_kg_m2: float  # wheel plus reflected motor and gearbox inertia, about the axle
    viscous_friction_nm_s: float  # bearing and gearbox losses, torque per rad/s
    floor_friction_coefficient: float  # roller-floor Coulomb coefficient on a normal floor
    # Rolling resistance: a torque c_rr N r opposing each wheel's rotation (roller deformation and
    # roller bearings). 0.06 matches the seed-000 energy per metre and kg (docs/decisions.md).
    rolling_resistance_coefficient: float = 0.06

    @property
    def k_m(self) -> float:
        """lx + ly, the lever arm of yaw rate in the Mecanum equations."""
        return self.half_wheelbase_m + self.half_track_m


@dataclass(frozen=True)
class DriveSpec:
    rated_torque_nm: float  # CiA 402 0x6076 (stored there in mNm)
    max_torque_permille: int  # CiA 402 0x6072, per thousand of rated torque
    max_speed_rad_s: float  # the drive cuts torque above this wheel speed
    encoder_counts_per_rev: int  # CiA 402 0x608F, at the wheel
    # Motor and power stage, all seen at the wheel (through the gearbox).
    torque_time_constant_s: float = 0.002  # current-loop bandwidth: torque follows its demand first-order
    torque_constant_nm_a: float = 1.0  # wheel torque per motor ampere
    peak_current_a: float = 25.0  # over-current trip level (above what max torque draws)
    overcurrent_trip_time_s: float = 0.010  # the current must stay above the peak this long to trip
    winding_resistance_ohm: float = 0.3  # copper losses I^2 R heat the winding
    thermal_resistance_k_w: float = 1.5  # winding to ambient, steady state
    thermal_time_constant_s: float = 300.0  # winding and housing, one first-order lag
    max_winding_temperature_c: float = 120.0  # over-temperature trip (insulation class B with margin)

    @property
    def max_torque_nm(self) -> float:
        return self.rated_torque_nm * self.max_torque_permille / 1000.0

    @property
    def max_torque_current_a(self) -> float:
        """The motor current at the power stage's torque limit (0x6072 at its maximum)."""
        return self.max_torque_nm / self.torque_constant_nm_a


@dataclass(frozen=True)
class MotionLimits:
    max_speed_m_s: float
    max_yaw_rate_rad_s: float
    max_accel_m_s2: float
    max_yaw_accel_rad_s2: float
    max_jerk_m_s3: float
    max_yaw_jerk_rad_s3: float


@dataclass(frozen=True)
class BatterySpec:
    capacity_ah: float
    nominal_voltage_v: float
    full_voltage_v: float
    empty_voltage_v: float
    internal_resistance_ohm: float  # ohmic: the instant sag under load
    idle_power_w: float  # onboard computer, sensors and drive logic
    drive_efficiency: float  # mechanical power out / electrical power in (motor, gearbox, inverter)
    # One RC polarisation element: the slow part of the sag (diffusion in the cells).
    polarisation_resistance_ohm: float = 0.02
    polarisation_time_constant_s: float = 60.0
    # Pack temperature: I^2 R heating into a lumped thermal mass that cools to ambient.
    heat_capacity_j_k: float = 15_000.0  # about 15 kg of cells and housing
    thermal_resistance_k_w: float = 0.5  # pack to ambient


@dataclass(frozen=True)
class ScannerSpec:
    """The safety laser scanner: a planar fan of beams, its origin in the body frame."""

    beam_count: int = 24
    field_of_view_deg: float = 350.0  # centred on body x; the 10 degree gap faces backwards
    range_min_m: float = 0.05
    range_max_m: float = 10.0
    rate_hz: float = 10.0
    range_noise_m: float = 0.02  # 1 sigma, per beam and scan
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0
    mount_height_m: float = 0.2  # above the floor: low enough to see another carrier's chassis

    @property
    def period_ms(self) -> int:
        return round(1000.0 / self.rate_hz)

    def beam_angles_rad(self) -> tuple[float, ...]:
        """Beam directions in the body frame, first to last counter-clockwise, evenly spaced with
        the first and last beam at the edges of the field of view."""
        fov = math.radians(self.field_of_view_deg)
        n = self.beam_count
        if n == 1:
            return (0.0,)
        # A full circle has no edges: n beams n gaps apart, else the first and last would coincide.
        gaps = n if self.field_of_view_deg >= 360.0 else n - 1
        return tuple(-fov / 2 + fov * i / gaps for i in range(n))


@dataclass(frozen=True)
class MarkerReaderSpec:
    """The downward camera that reads the floor codes at graph nodes (Kiva-style)."""

    read_radius_m: float = 0.05  # the code is decoded when its centre is this close to the camera axis
    rate_hz: float = 50.0
    offset_noise_m: float = 0.002  # 1 sigma, per axis
    angle_noise_rad: float = 0.005
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0


@dataclass(frozen=True)
class SafetySpec:
    """The protective and warning fields the scanner keeps clear (onboard/protective_field.py).

    Stopping distance at speed v: v * reaction_time_s + v^2 / (2 stop_decel_m_s2). The reaction time
    covers the scanner period, the decision and the drives' torque response."""

    reaction_time_s: float = 0.2
    stop_decel_m_s2: float = 1.5  # the protective stop; well inside the floor's grip (0.6 g on mu 0.6)
    protective_margin_m: float = 0.15  # added ahead of the stopping distance and on both sides
    warning_speed_m_s: float = 0.3  # the speed allowed while the warning field is occupied
    warning_time_s: float = 1.5  # the warning field reaches this long at full speed beyond the protective
    warning_lateral_m: float = 1.5  # the warning field is this much wider than the lane on each side
    restart_delay_s: float = 1.0  # the protective field clear this long before the vehicle moves again
    estop_distance_m: float = 0.5  # the most an e-stop press at full speed may travel before standstill


@dataclass(frozen=True)
class VehicleSpec:
    manufacturer: str
    series_name: str
    chassis: ChassisSpec
    wheels: WheelSpec
    drive: DriveSpec
    limits: MotionLimits
    battery: BatterySpec
    scanner: ScannerSpec
    marker_reader: MarkerReaderSpec
    safety: SafetySpec
    source: str  # the file it came from, for error messages and the run record


def load_vehicle(path: Path = DEFAULT_VEHICLE_FILE) -> VehicleSpec:
    root = load_yaml_file(path)
    root.reject_unknown({"vehicle"})
    return vehicle_from_fields(root.mapping("vehicle"))


def vehicle_from_fields(v: Fields) -> VehicleSpec:
    v.reject_unknown({"manufacturer", "series_name", "chassis", "wheels", "drive", "limits", "battery", "sensors",
                      "safety"})
    c = v.mapping("chassis")
    c.reject_unknown({"length_m", "width_m", "height_m", "mass_kg"})
    w = v.mapping("wheels")
    w.reject_unknown(
        {"radius_m", "half_wheelbase_m", "half_track_m", "inertia_kg_m2", "viscous_friction_nm_s",
         "floor_friction_coefficient", "rolling_resistance_coefficient"}
    )
    d = v.mapping("drive")
    lim = v.mapping("limits")
    lim.reject_unknown(
        {"max_speed_m_s", "max_yaw_rate_rad_s", "max_accel_m_s2", "max_yaw_accel_rad_s2", "max_jerk_m_s3",
         "max_yaw_jerk_rad_s3"}
    )
    b = v.mapping("battery")
    sensors = v.mapping("sensors", {})
    sensors.reject_unknown({"scanner", "marker_reader"})
    spec = VehicleSpec(
        manufacturer=v.string("manufacturer"),
        series_name=v.string("series_name"),
        chassis=ChassisSpec(
            length_m=c.positive("length_m"),
            width_m=c.positive("width_m"),
            height_m=c.positive("height_m"),
            mass_kg=c.positive("mass_kg"),
        ),
        wheels=WheelSpec(
            radius_m=w.positive("radius_m"),
            half_wheelbase_m=w.positive("half_wheelbase_m"),
            half_track_m=w.positive("half_track_m"),
            inertia_kg_m2=w.positive("inertia_kg_m2"),
            viscous_friction_nm_s=w.number("viscous_friction_nm_s", min_value=0.0),
            floor_friction_coefficient=w.positive("floor_friction_coefficient"),
            rolling_resistance_coefficient=w.number("rolling_resistance_coefficient",
                                                    WheelSpec.rolling_resistance_coefficient,
                                                    min_value=0.0, max_value=0.5),
        ),
        drive=_drive(d),
        limits=MotionLimits(
            max_speed_m_s=lim.positive("max_speed_m_s"),
            max_yaw_rate_rad_s=lim.positive("max_yaw_rate_rad_s"),
            max_accel_m_s2=lim.positive("max_accel_m_s2"),
            max_yaw_accel_rad_s2=lim.positive("max_yaw_accel_rad_s2"),
            max_jerk_m_s3=lim.positive("max_jerk_m_s3"),
            max_yaw_jerk_rad_s3=lim.positive("max_yaw_jerk_rad_s3"),
        ),
        battery=_battery(b),
        scanner=_scanner(sensors.mapping("scanner", {})),
        marker_reader=_marker_reader(sensors.mapping("marker_reader", {})),
        safety=_safety(v.mapping("safety", {})),
        source=v.source,
    )
    if spec.wheels.half_wheelbase_m * 2 > spec.chassis.length_m:
        raise w.error("half_wheelbase_m", f"at most half the chassis length ({spec.chassis.length_m / 2} m)",
                      spec.wheels.half_wheelbase_m)
    return spec


def _drive(f: Fields) -> DriveSpec:
    f.reject_unknown({"rated_torque_nm", "max_torque_permille", "max_speed_rad_s", "encoder_counts_per_rev",
                      "torque_time_constant_s", "torque_constant_nm_a", "peak_current_a", "overcurrent_trip_time_s",
                      "winding_resistance_ohm", "thermal_resistance_k_w", "thermal_time_constant_s",
                      "max_winding_temperature_c"})
    d = DriveSpec
    spec = DriveSpec(
        rated_torque_nm=f.positive("rated_torque_nm"),
        max_torque_permille=f.integer("max_torque_permille", min_value=1, max_value=32767),
        max_speed_rad_s=f.positive("max_speed_rad_s"),
        encoder_counts_per_rev=f.integer("encoder_counts_per_rev", min_value=4),
        # from 0.2 ms: the step is exact (1 - exp(-dt/tau)), and a faster loop settles within one 1 ms tick anyway
        torque_time_constant_s=f.number("torque_time_constant_s", d.torque_time_constant_s, min_value=0.0002,
                                        max_value=0.1),
        torque_constant_nm_a=f.positive("torque_constant_nm_a", d.torque_constant_nm_a),
        peak_current_a=f.positive("peak_current_a", d.peak_current_a),
        overcurrent_trip_time_s=f.number("overcurrent_trip_time_s", d.overcurrent_trip_time_s, min_value=0.001,
                                         max_value=1.0),
        winding_resistance_ohm=f.number("winding_resistance_ohm", d.winding_resistance_ohm, min_value=0.0),
        thermal_resistance_k_w=f.positive("thermal_resistance_k_w", d.thermal_resistance_k_w),
        thermal_time_constant_s=f.positive("thermal_time_constant_s", d.thermal_time_constant_s),
        max_winding_temperature_c=f.number("max_winding_temperature_c", d.max_winding_temperature_c,
                                           min_value=40.0, max_value=250.0),
    )
    if spec.peak_current_a <= spec.max_torque_current_a:
        # the drive would trip on its own torque limit
        raise f.error("peak_current_a", f"above the current at max torque ({spec.max_torque_current_a:g} A = "
                      "rated_torque_nm * max_torque_permille / 1000 / torque_constant_nm_a)", spec.peak_current_a)
    return spec


def _battery(f: Fields) -> BatterySpec:
    f.reject_unknown({"capacity_ah", "nominal_voltage_v", "full_voltage_v", "empty_voltage_v",
                      "internal_resistance_ohm", "idle_power_w", "drive_efficiency", "polarisation_resistance_ohm",
                      "polarisation_time_constant_s", "heat_capacity_j_k", "thermal_resistance_k_w"})
    d = BatterySpec
    spec = BatterySpec(
        capacity_ah=f.positive("capacity_ah"),
        nominal_voltage_v=f.positive("nominal_voltage_v"),
        full_voltage_v=f.positive("full_voltage_v"),
        empty_voltage_v=f.positive("empty_voltage_v"),
        internal_resistance_ohm=f.number("internal_resistance_ohm", min_value=0.0),
        idle_power_w=f.number("idle_power_w", min_value=0.0),
        drive_efficiency=f.number("drive_efficiency", min_value=0.05, max_value=1.0),
        polarisation_resistance_ohm=f.number("polarisation_resistance_ohm", d.polarisation_resistance_ohm,
                                             min_value=0.0),
        polarisation_time_constant_s=f.positive("polarisation_time_constant_s", d.polarisation_time_constant_s),
        heat_capacity_j_k=f.positive("heat_capacity_j_k", d.heat_capacity_j_k),
        thermal_resistance_k_w=f.positive("thermal_resistance_k_w", d.thermal_resistance_k_w),
    )
    if spec.empty_voltage_v >= spec.full_voltage_v:
        raise f.error("empty_voltage_v", f"below full_voltage_v ({spec.full_voltage_v})", spec.empty_voltage_v)
    return spec


def _scanner(f: Fields) -> ScannerSpec:
    f.reject_unknown({"beam_count", "field_of_view_deg", "range_min_m", "range_max_m", "rate_hz", "range_noise_m",
                      "mount_x_m", "mount_y_m", "mount_height_m"})
    # Imported here: interfaces.can.layout imports this module (wheel names).
    from interfaces.can.layout import SCAN_MAX_BEAMS  # noqa: PLC0415

    d = ScannerSpec()
    spec = ScannerSpec(
        beam_count=f.integer("beam_count", d.beam_count, min_value=1, max_value=SCAN_MAX_BEAMS),
        field_of_view_deg=f.number("field_of_view_deg", d.field_of_view_deg, min_value=1.0, max_value=360.0),
        range_min_m=f.number("range_min_m", d.range_min_m, min_value=0.0),
        range_max_m=f.positive("range_max_m", d.range_max_m),
        rate_hz=f.number("rate_hz", d.rate_hz, min_value=1.0, max_value=100.0),
        range_noise_m=f.number("range_noise_m", d.range_noise_m, min_value=0.0),
        mount_x_m=f.number("mount_x_m", d.mount_x_m),
        mount_y_m=f.number("mount_y_m", d.mount_y_m),
        mount_height_m=f.positive("mount_height_m", d.mount_height_m),
    )
    if spec.range_min_m >= spec.range_max_m:
        raise f.error("range_min_m", f"below range_max_m ({spec.range_max_m})", spec.range_min_m)
    _check_whole_ms(f, "rate_hz", spec.rate_hz)
    return spec


def _check_whole_ms(f: Fields, key: str, rate_hz: float) -> None:
    """Firmware runs on a 1 ms tick: a sample period must be a whole number of milliseconds."""
    period_ms = 1000.0 / rate_hz
    if abs(period_ms - round(period_ms)) > 1e-9:
        raise f.error(key, "a rate whose period is a whole number of ms (e.g. 10, 12.5, 20, 50)", rate_hz)


def _marker_reader(f: Fields) -> MarkerReaderSpec:
    f.reject_unknown({"read_radius_m", "rate_hz", "offset_noise_m", "angle_noise_rad", "mount_x_m", "mount_y_m"})
    d = MarkerReaderSpec()
    _check_whole_ms(f, "rate_hz", f.number("rate_hz", d.rate_hz, min_value=1.0, max_value=1000.0))
    return MarkerReaderSpec(
        read_radius_m=f.positive("read_radius_m", d.read_radius_m),
        rate_hz=f.number("rate_hz", d.rate_hz, min_value=1.0, max_value=1000.0),
        offset_noise_m=f.number("offset_noise_m", d.offset_noise_m, min_value=0.0),
        angle_noise_rad=f.number("angle_noise_rad", d.angle_noise_rad, min_value=0.0),
        mount_x_m=f.number("mount_x_m", d.mount_x_m),
        mount_y_m=f.number("mount_y_m", d.mount_y_m),
    )


def _safety(f: Fields) -> SafetySpec:
    f.reject_unknown({"reaction_time_s", "stop_decel_m_s2", "protective_margin_m", "warning_speed_m_s",
                      "warning_time_s", "warning_lateral_m", "restart_delay_s", "estop_distance_m"})
    d = SafetySpec()
    return SafetySpec(
        reaction_time_s=f.number("reaction_time_s", d.reaction_time_s, min_value=0.0, max_value=2.0),
        stop_decel_m_s2=f.positive("stop_decel_m_s2", d.stop_decel_m_s2),
        protective_margin_m=f.number("protective_margin_m", d.protective_margin_m, min_value=0.0, max_value=2.0),
        warning_speed_m_s=f.number("warning_speed_m_s", d.warning_speed_m_s, min_value=0.0),
        warning_time_s=f.number("warning_time_s", d.warning_time_s, min_value=0.0, max_value=10.0),
        warning_lateral_m=f.number("warning_lateral_m", d.warning_lateral_m, min_value=0.0, max_value=5.0),
        restart_delay_s=f.number("restart_delay_s", d.restart_delay_s, min_value=0.0, max_value=60.0),
        estop_distance_m=f.positive("estop_distance_m", d.estop_distance_m),
    )
