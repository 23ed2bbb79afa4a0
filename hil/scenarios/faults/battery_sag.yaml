# Fault scenario 'battery_sag': agv1's pack voltage drops by 6 V for 10 s (a weak cell under load).
# Expected: the BMS frames and the VDA 5050 batteryState show it; the run goes on.
scenario:
  name: fault_battery_sag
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
    - {at_s: 10, agv: agv1, fault: battery_sag, voltage_drop_v: 6.0, duration_s: 10}
