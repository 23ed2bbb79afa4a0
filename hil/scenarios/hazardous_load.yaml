# Hazardous load (issue 6, seed 001; decision 56): agv1 carries a hazardous load along the south aisle,
# A2 -> A4. agv2 stands idle at B3, one hop off the aisle's middle node A3: within the 2-hop separation
# of the loaded leg. The fleet moves it (a move order, reserved and released like any other) to a free
# node outside the zone before the load passes. agv3 idles at C5, outside the zone: it is left alone.
# The summary's hazard_overlap_ratio (seed 001's definition, on the vehicles' reported last nodes per
# fleet step while the load is on board) must be 0.
scenario:
  name: hazardous_load
  layout: small_warehouse
  vehicle: mx1
  seed: 11
  time_limit_s: 90
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: B3}
    - {serial: agv3, start_node: C5}
  tasks:
    - {from: A2, to: A4, release_s: 0, hazardous: true}
fleet:
  hazard_separation_hops: 2
