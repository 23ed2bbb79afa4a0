# Fault scenario 'estop': The e-stop on agv1 is pressed for 4 s; an operator resumes the vehicle a second after the release.
# Expected: onboard ESTOP within one e-stop frame, quick stop, eStopPressed warning; AUTO again after
# the resume; the task finishes.
scenario:
  name: fault_estop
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
    - {at_s: 10, agv: agv1, fault: estop, duration_s: 4}
