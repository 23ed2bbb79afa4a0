# Fault scenario 'slippery_patch': An oil patch (friction 0.03) covers the pick point A2 on the south aisle from the start.
# Expected: agv1's wheels slip as it brakes into A2 and accelerates out (0.03 g < its 0.05 g ramps);
# wheel odometry and ground truth diverge; the run goes on.
scenario:
  name: fault_slippery_patch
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
    - {at_s: 0, fault: slippery_patch, min: [3.3, 1.4], max: [5.5, 2.6], friction_coefficient: 0.03}
