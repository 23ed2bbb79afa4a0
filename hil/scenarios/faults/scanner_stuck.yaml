# Fault scenario 'scanner_stuck': agv1's safety scanner keeps sending one scan for 4 s.
# Expected: onboard sees no new scan for 250 ms: a STOP (sensorStale WARNING, protective stop), and on
# again once new scans arrive and the field has been clear for 1 s.
scenario:
  name: fault_scanner_stuck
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
    - {at_s: 12, agv: agv1, fault: scanner_stuck, duration_s: 4}
