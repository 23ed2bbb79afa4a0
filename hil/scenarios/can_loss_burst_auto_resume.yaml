# agv1's bus loses every frame for 100 ms, as in faults/can_loss_burst.yaml, with the fleet's error-recovery
# policy on (decision 77). Expected: FAULT (pdoTimeout, sensorStale) at 12 s, the fleet's resume 1 s later,
# agv1 in AUTO again and its task done by agv1 on its first attempt.
scenario:
  name: can_loss_burst_auto_resume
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
    - {at_s: 12, agv: agv1, fault: can_loss_burst, duration_s: 0.1}
fleet:
  auto_resume: {}   # the communication faults of fleet_manager/auto_resume.py, resumed after 1 s
