# Fault scenario 'imu_bias_step': agv1's gyro bias jumps by 0.02 rad/s (1.1 deg/s) mid-route.
# Expected: the EKF's bias state absorbs it; the heading error it causes shows in the trajectories.
scenario:
  name: fault_imu_bias_step
  layout: small_warehouse
  vehicle: mx1
  seed: 11
  time_limit_s: 150
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P2}
  tasks:
    - {from: A2, to: C4, release_s: 0}
    - {from: C2, to: A4, release_s: 30}
  faults:
    - {at_s: 10, agv: agv1, fault: imu_bias_step, gyro_rad_s: 0.02}
