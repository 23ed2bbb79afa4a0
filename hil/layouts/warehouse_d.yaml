# Warehouse D (a transfer layout of the warehouse-navigation description): a cross-dock, no shelving;
# conveyor stations on a 5 m grid.
# Floor 20.0 x 20.0 m, all of it usable: the '1.0 m perimeter walls' of the description are read as walls
# 1.0 m thick (and 1.0 m high) standing outside the floor rectangle, as the loader places every wall.
# The grid points inside the floor are x, y in {5, 10, 15}; six of the nine carry a conveyor
# station 2.0 x 1.0 m (running east-west), 1.0 m high (the description places them at random; this
# file fixes one draw). Lanes run midway between the grid lines (x, y in {2.5, 7.5, 12.5, 17.5}),
# 1.5 m from the stations' ends and 2.0 m from their faces. Each station has a transfer point T*
# 0.8 m off its north face, on a spur from the lane north of it. P1-P3 are parking spots by the south
# wall. Every node holds heading 0 and carries a floor marker whose id is its position in this list.
layout:
  name: warehouse_d
  map_id: warehouse_d
  floor: {size_m: [20.0, 20.0]}
  walls: {thickness_m: 1.0, height_m: 1.0}
  stations:
    - {id: C1, center: [5.0, 5.0], size_m: [2.0, 1.0], height_m: 1.0}
    - {id: C2, center: [10.0, 5.0], size_m: [2.0, 1.0], height_m: 1.0}
    - {id: C3, center: [15.0, 10.0], size_m: [2.0, 1.0], height_m: 1.0}
    - {id: C4, center: [5.0, 10.0], size_m: [2.0, 1.0], height_m: 1.0}
    - {id: C5, center: [10.0, 15.0], size_m: [2.0, 1.0], height_m: 1.0}
    - {id: C6, center: [15.0, 15.0], size_m: [2.0, 1.0], height_m: 1.0}
  nodes:
    - {id: P1, position: [5.0, 1.0], description: parking 1}
    - {id: P2, position: [10.0, 1.0], description: parking 2}
    - {id: P3, position: [15.0, 1.0], description: parking 3}
    - {id: a1, position: [2.5, 2.5], description: lane crossing at (2.5 2.5)}
    - {id: b1, position: [7.5, 2.5], description: lane crossing at (7.5 2.5)}
    - {id: c1, position: [12.5, 2.5], description: lane crossing at (12.5 2.5)}
    - {id: d1, position: [17.5, 2.5], description: lane crossing at (17.5 2.5)}
    - {id: a2, position: [2.5, 7.5], description: lane crossing at (2.5 7.5)}
    - {id: b2, position: [7.5, 7.5], description: lane crossing at (7.5 7.5)}
    - {id: c2, position: [12.5, 7.5], description: lane crossing at (12.5 7.5)}
    - {id: d2, position: [17.5, 7.5], description: lane crossing at (17.5 7.5)}
    - {id: a3, position: [2.5, 12.5], description: lane crossing at (2.5 12.5)}
    - {id: b3, position: [7.5, 12.5], description: lane crossing at (7.5 12.5)}
    - {id: c3, position: [12.5, 12.5], description: lane crossing at (12.5 12.5)}
    - {id: d3, position: [17.5, 12.5], description: lane crossing at (17.5 12.5)}
    - {id: a4, position: [2.5, 17.5], description: lane crossing at (2.5 17.5)}
    - {id: b4, position: [7.5, 17.5], description: lane crossing at (7.5 17.5)}
    - {id: c4, position: [12.5, 17.5], description: lane crossing at (12.5 17.5)}
    - {id: d4, position: [17.5, 17.5], description: lane crossing at (17.5 17.5)}
    - {id: J1, position: [5.0, 2.5], description: south lane at parking 1}
    - {id: J2, position: [10.0, 2.5], description: south lane at parking 2}
    - {id: J3, position: [15.0, 2.5], description: south lane at parking 3}
    - {id: JC1, position: [5.0, 7.5], description: lane junction of the spur to C1}
    - {id: T1, position: [5.0, 6.3], description: transfer point of conveyor C1 (north face)}
    - {id: JC2, position: [10.0, 7.5], description: lane junction of the spur to C2}
    - {id: T2, position: [10.0, 6.3], description: transfer point of conveyor C2 (north face)}
    - {id: JC3, position: [15.0, 12.5], description: lane junction of the spur to C3}
    - {id: T3, position: [15.0, 11.3], description: transfer point of conveyor C3 (north face)}
    - {id: JC4, position: [5.0, 12.5], description: lane junction of the spur to C4}
    - {id: T4, position: [5.0, 11.3], description: transfer point of conveyor C4 (north face)}
    - {id: JC5, position: [10.0, 17.5], description: lane junction of the spur to C5}
    - {id: T5, position: [10.0, 16.3], description: transfer point of conveyor C5 (north face)}
    - {id: JC6, position: [15.0, 17.5], description: lane junction of the spur to C6}
    - {id: T6, position: [15.0, 16.3], description: transfer point of conveyor C6 (north face)}
  edges:
    - {from: P1, to: J1}
    - {from: P2, to: J2}
    - {from: P3, to: J3}
    - {from: a1, to: J1}
    - {from: J1, to: b1}
    - {from: b1, to: J2}
    - {from: J2, to: c1}
    - {from: c1, to: J3}
    - {from: J3, to: d1}
    - {from: a2, to: JC1}
    - {from: JC1, to: b2}
    - {from: b2, to: JC2}
    - {from: JC2, to: c2}
    - {from: c2, to: d2}
    - {from: a3, to: JC4}
    - {from: JC4, to: b3}
    - {from: b3, to: c3}
    - {from: c3, to: JC3}
    - {from: JC3, to: d3}
    - {from: a4, to: b4}
    - {from: b4, to: JC5}
    - {from: JC5, to: c4}
    - {from: c4, to: JC6}
    - {from: JC6, to: d4}
    - {from: a1, to: a2}
    - {from: a2, to: a3}
    - {from: a3, to: a4}
    - {from: b1, to: b2}
    - {from: b2, to: b3}
    - {from: b3, to: b4}
    - {from: c1, to: c2}
    - {from: c2, to: c3}
    - {from: c3, to: c4}
    - {from: d1, to: d2}
    - {from: d2, to: d3}
    - {from: d3, to: d4}
    - {from: T1, to: JC1}
    - {from: T2, to: JC2}
    - {from: T3, to: JC3}
    - {from: T4, to: JC4}
    - {from: T5, to: JC5}
    - {from: T6, to: JC6}
