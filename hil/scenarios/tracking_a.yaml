# Route tracking (issue 4): one MX-1 alone in warehouse A, so that nothing in its warning field caps
# it at 0.3 m/s (warehouse_a.yaml has two carriers, which slow each other down). The tasks run the
# long lanes at the orders' maxSpeed of 1.0 m/s (the fleet default, and the MX-1's max_speed_m_s): the
# 14 m south face of row 1 (PW0-IW0-C0-IE0-PE0), the east end-of-row lane, the 14 m north face of
# row 3 (PE3 ... PW3), the inner lanes through the staging area, and one run over the wet patch wet1
# (mu 0.15) on the central lane C0-ST. Pick and drop points turn the route back on itself (180 degree
# reversals) and the lanes meet at right angles: bench/route_tracking.py measures the cross-track error
# on the straights and at the corners, and the arrival at every node against its allowed deviation.
scenario:
  name: tracking_a
  layout: warehouse_a
  vehicle: mx1
  seed: 41
  time_limit_s: 400
  agvs:
    - {serial: agv1, start_node: P2}
  tasks:
    - {from: PW0, to: PE0, release_s: 0}
    - {from: PE3, to: PW3, release_s: 0}
    - {from: PW2, to: PE1, release_s: 0}
    - {from: PE1, to: ST, release_s: 0}
    - {from: ST, to: PW0, release_s: 0}
