# Warehouse C (a transfer layout of the warehouse-navigation description): A's six shelving units
# (3.0 x 0.8 m, 2.5 m high) turned to 45 degrees, so aisles and lanes run diagonally.
# Floor 20.0 x 20.0 m, all of it usable: the '1.0 m perimeter walls' of the description are read as walls
# 1.0 m thick (and 1.0 m high) standing outside the floor rectangle, as the loader places every wall.
# The block is laid out in its own frame (u along the shelves, at 45 degrees; v across them, at 135
# degrees; origin at the floor's centre) and turned into world coordinates: rows at v = -2.8, 0, 2.8
# (2.0 m aisles between faces), two shelves per row at u = -3 and 3 (a 3.0 m cross aisle between
# them), lanes along u at v = -4.2, -1.4, 1.4, 4.2 (1.0 m from the faces), end-of-row lanes along v at
# u = -5.25 and 5.25 (0.75 m from the row ends: 1.5 m end-of-row clearance) and the cross aisle at
# u = 0. Node names give the frame: column a..e = u -5.25, -3, 0, 3, 5.25; row 0..3 = the u lanes.
# Every node holds heading 45 degrees: the vehicle keeps its long axis along the aisles, where it
# shows its 0.6 m width across them, and never turns (it is Mecanum: it drives the end-of-row and
# cross lanes sideways). Parking P1-P3 are bays off the west end-of-row lane, 1.75 m out along u.
# Five goal points (descriptions 'goal N'): both ends of aisles 1 and 2 and the staging area ST at
# the centre. Every node carries a floor marker whose id is its position in this list.
layout:
  name: warehouse_c
  map_id: warehouse_c
  floor: {size_m: [20.0, 20.0]}
  walls: {thickness_m: 1.0, height_m: 1.0}
  shelves:
    - {id: S1, center: [9.859, 5.899], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
    - {id: S2, center: [14.101, 10.141], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
    - {id: S3, center: [7.879, 7.879], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
    - {id: S4, center: [12.121, 12.121], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
    - {id: S5, center: [5.899, 9.859], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
    - {id: S6, center: [10.141, 14.101], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 45}
  nodes:
    - {id: P1, position: [8.02, 2.08], theta_deg: 45, description: parking 1}
    - {id: P2, position: [6.04, 4.06], theta_deg: 45, description: parking 2}
    - {id: P3, position: [4.06, 6.04], theta_deg: 45, description: parking 3}
    - {id: a0, position: [9.258, 3.318], theta_deg: 45, description: south-west end of south-east face of row 1}
    - {id: b0, position: [10.849, 4.909], theta_deg: 45, description: pick point on south-east face of row 1}
    - {id: c0, position: [12.97, 7.03], theta_deg: 45, description: cross aisle at south-east face of row 1}
    - {id: d0, position: [15.091, 9.151], theta_deg: 45, description: pick point on south-east face of row 1}
    - {id: e0, position: [16.682, 10.742], theta_deg: 45, description: north-east end of south-east face of row 1}
    - {id: a1, position: [7.278, 5.298], theta_deg: 45, description: goal 1 - south-west end of aisle 1}
    - {id: b1, position: [8.869, 6.889], theta_deg: 45, description: pick point on aisle 1}
    - {id: c1, position: [10.99, 9.01], theta_deg: 45, description: cross aisle at aisle 1}
    - {id: d1, position: [13.111, 11.131], theta_deg: 45, description: pick point on aisle 1}
    - {id: e1, position: [14.702, 12.722], theta_deg: 45, description: goal 3 - north-east end of aisle 1}
    - {id: a2, position: [5.298, 7.278], theta_deg: 45, description: goal 2 - south-west end of aisle 2}
    - {id: b2, position: [6.889, 8.869], theta_deg: 45, description: pick point on aisle 2}
    - {id: c2, position: [9.01, 10.99], theta_deg: 45, description: cross aisle at aisle 2}
    - {id: d2, position: [11.131, 13.111], theta_deg: 45, description: pick point on aisle 2}
    - {id: e2, position: [12.722, 14.702], theta_deg: 45, description: goal 4 - north-east end of aisle 2}
    - {id: a3, position: [3.318, 9.258], theta_deg: 45, description: south-west end of north-west face of row 3}
    - {id: b3, position: [4.909, 10.849], theta_deg: 45, description: pick point on north-west face of row 3}
    - {id: c3, position: [7.03, 12.97], theta_deg: 45, description: cross aisle at north-west face of row 3}
    - {id: d3, position: [9.151, 15.091], theta_deg: 45, description: pick point on north-west face of row 3}
    - {id: e3, position: [10.742, 16.682], theta_deg: 45, description: north-east end of north-west face of row 3}
    - {id: ST, position: [10.0, 10.0], theta_deg: 45, description: goal 5 - staging area (cross aisle at the centre)}
  edges:
    - {from: P1, to: a0}
    - {from: P2, to: a1}
    - {from: P3, to: a2}
    - {from: a0, to: b0}
    - {from: b0, to: c0}
    - {from: c0, to: d0}
    - {from: d0, to: e0}
    - {from: a1, to: b1}
    - {from: b1, to: c1}
    - {from: c1, to: d1}
    - {from: d1, to: e1}
    - {from: a2, to: b2}
    - {from: b2, to: c2}
    - {from: c2, to: d2}
    - {from: d2, to: e2}
    - {from: a3, to: b3}
    - {from: b3, to: c3}
    - {from: c3, to: d3}
    - {from: d3, to: e3}
    - {from: a0, to: a1}
    - {from: a1, to: a2}
    - {from: a2, to: a3}
    - {from: e0, to: e1}
    - {from: e1, to: e2}
    - {from: e2, to: e3}
    - {from: c0, to: c1}
    - {from: c1, to: ST}
    - {from: ST, to: c2}
    - {from: c2, to: c3}
