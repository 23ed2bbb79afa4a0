# Warehouse A: two MX-1 carriers serve six transport tasks between pick points on both shelf blocks
# and the staging area; every run to or from the staging area crosses the wet patch wet1 (mu 0.15).
scenario:
  name: warehouse_a
  layout: warehouse_a
  vehicle: mx1
  seed: 11
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P3}
  tasks:
    - {from: PW1, to: PE2, release_s: 0}
    - {from: PE1, to: PW2, release_s: 0}
    - {from: PW3, to: PE0, release_s: 20}
    - {from: PE3, to: ST, release_s: 30}
    - {from: PW0, to: PE1, release_s: 45}
    - {from: ST, to: PW1, release_s: 60}
