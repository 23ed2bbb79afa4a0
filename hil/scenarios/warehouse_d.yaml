# Warehouse D (cross-dock, conveyor stations on a 5 m grid): two MX-1 carriers move six loads between
# the conveyors' transfer points.
scenario:
  name: warehouse_d
  layout: warehouse_d
  vehicle: mx1
  seed: 14
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P3}
  tasks:
    - {from: T1, to: T6, release_s: 0}
    - {from: T3, to: T4, release_s: 0}
    - {from: T2, to: T5, release_s: 20}
    - {from: T6, to: T1, release_s: 30}
    - {from: T4, to: T2, release_s: 45}
    - {from: T5, to: T3, release_s: 60}
