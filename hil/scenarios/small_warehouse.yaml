# The default scenario before warehouse A (issue 2): two MX-1 carriers, six tasks in the small warehouse;
# kept to compare the bench across revisions on the same work (bench/rtf_before_after.py).
scenario:
  name: small_warehouse
  layout: small_warehouse
  vehicle: mx1
  seed: 7
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P2}
  tasks:
    - {from: A2, to: C4, release_s: 0}
    - {from: A4, to: B2, release_s: 0}
    - {from: C2, to: A4, release_s: 20}
    - {from: B4, to: C2, release_s: 30}
    - {from: B2, to: A2, release_s: 45}
    - {from: C4, to: B4, release_s: 60}
