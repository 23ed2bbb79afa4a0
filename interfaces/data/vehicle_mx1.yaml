# MX-1: a 120 kg Mecanum carrier for totes and light racks (the default vehicle of the benches).
vehicle:
  manufacturer: agv-stack
  series_name: MX-1
  chassis:
    length_m: 0.80
    width_m: 0.60
    height_m: 0.30
    mass_kg: 120.0
  wheels:
    radius_m: 0.0762           # 6 inch Mecanum wheel
    half_wheelbase_m: 0.30
    half_track_m: 0.25
    inertia_kg_m2: 0.05        # wheel + motor rotor through a 1:20 gearbox
    viscous_friction_nm_s: 0.05
    floor_friction_coefficient: 0.6
    rolling_resistance_coefficient: 0.06  # polyurethane rollers on concrete; fits the seed-000 energy model
  drive:
    rated_torque_nm: 10.0      # at the wheel, after the gearbox
    max_torque_permille: 2000  # 2x rated for acceleration peaks
    max_speed_rad_s: 30.0      # 2.3 m/s at the rim
    encoder_counts_per_rev: 16384
    torque_time_constant_s: 0.002   # current loop, about 80 Hz torque bandwidth
    torque_constant_nm_a: 1.0       # at the wheel: 0.055 Nm/A motor through 1:20 at 0.9
    peak_current_a: 25.0            # over-current trip; max torque (20 Nm) draws 20 A
    overcurrent_trip_time_s: 0.010
    winding_resistance_ohm: 0.3
    thermal_resistance_k_w: 1.5     # 63 W (14.5 A) continuous reaches the trip temperature
    thermal_time_constant_s: 300.0
    max_winding_temperature_c: 120.0
  limits:
    max_speed_m_s: 1.0
    max_yaw_rate_rad_s: 1.0
    max_accel_m_s2: 0.5
    max_yaw_accel_rad_s2: 1.0
    max_jerk_m_s3: 2.0
    max_yaw_jerk_rad_s3: 2.0
  battery:
    capacity_ah: 40.0
    nominal_voltage_v: 48.0
    full_voltage_v: 54.6
    empty_voltage_v: 42.0
    internal_resistance_ohm: 0.05
    idle_power_w: 60.0
    drive_efficiency: 0.85
    polarisation_resistance_ohm: 0.02
    polarisation_time_constant_s: 60.0
    heat_capacity_j_k: 15000.0      # about 15 kg of cells and housing
    thermal_resistance_k_w: 0.5
  sensors:
    scanner:                   # safety laser scanner at the chassis centre, 0.2 m above the floor
      beam_count: 24
      field_of_view_deg: 350.0
      range_min_m: 0.05
      range_max_m: 10.0
      rate_hz: 10.0
      range_noise_m: 0.02
      mount_height_m: 0.2
    marker_reader:             # downward camera reading the floor codes at graph nodes
      read_radius_m: 0.10        # a 20 cm wide downward view: codes stay in sight 10 cm off the line
      rate_hz: 50.0
      offset_noise_m: 0.002
      angle_noise_rad: 0.005
  safety:                      # the scanner's fields (onboard/protective_field.py)
    reaction_time_s: 0.2       # scanner period + decision + torque response
    stop_decel_m_s2: 1.5
    protective_margin_m: 0.15
    warning_speed_m_s: 0.3
    warning_time_s: 1.5
    warning_lateral_m: 1.5     # people approach from the side: the warning field reaches past the lane
    restart_delay_s: 1.0
    estop_distance_m: 0.5      # at full speed, from the press to standstill
