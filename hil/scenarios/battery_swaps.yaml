# Battery swaps (issue 6): four MX-1 carriers in the small warehouse, one swap station on the parking
# spur P1 (a dead end: a vehicle on the dock blocks no lane; its swap order exits back to A1).
# agv2 and agv4 start with their packs just above the fleet's floor (0.2 + the 300 s standby reserve =
# 0.2026): agv2 is refused its first task and swaps at once, agv4 does one task and then swaps.
# agv3's front-left drive trips on its way to its first pick: the fleet requeues that task and another
# vehicle does it. The station's swap time is shortened to 10 s (a real one takes 120 s) to keep the run
# short; the vehicle gives a swap up after 10 s + 30 s without a new pack.
scenario:
  name: battery_swaps
  layout: small_warehouse
  vehicle: mx1
  seed: 17
  time_limit_s: 150
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: B1}
    - {serial: agv2, start_node: A1, initial_soc: 0.2032}
    - {serial: agv3, start_node: P2}
    - {serial: agv4, start_node: C1, initial_soc: 0.2045}
  tasks:
    - {from: B4, to: C2, release_s: 0}
    - {from: A2, to: A4, release_s: 0}
    - {from: C2, to: B2, release_s: 0}
    - {from: A4, to: C4, release_s: 20}
    - {from: C4, to: A2, release_s: 30}
  faults:
    - {at_s: 3.5, agv: agv3, fault: drive_fault, drive: front_left, kind: overcurrent}
fleet:
  swap_stations:
    - {node: P1, capacity: 1, swap_time_s: 10}
