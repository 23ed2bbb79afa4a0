# Fault scenario 'pedestrian_step_in': A pedestrian steps into agv1's path 2 m ahead of it, among three others walking the aisles.
# Expected: the pedestrian and the contact, if any, are in the log.
scenario:
  name: fault_pedestrian_step_in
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
  pedestrians: {count: 3}
  faults:
    - {at_s: 10, agv: agv1, fault: pedestrian_step_in, distance_ahead_m: 2.0}
