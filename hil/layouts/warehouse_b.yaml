# Warehouse B (a transfer layout of the warehouse-navigation description): A with 2.5 m aisles and
# 0.6 m deep shelves (3.0 x 0.6 m, 2.5 m high), rows 3.1 m apart; otherwise as A.
# Floor 20.0 x 20.0 m, all of it usable: the '1.0 m perimeter walls' of the description are read as walls
# 1.0 m thick (and 1.0 m high) standing outside the floor rectangle, as the loader places every wall.
# West block x 1.5..4.5 m, east block x 15.5..18.5 m, 1.5 m end-of-row lanes by the walls, lanes
# 1.25 m from the faces inside the aisles and 1.0 m outside the outer rows, staging ST in the middle,
# parking P1-P3 by the south wall, five goal points (descriptions 'goal N'). No friction zones.
# Every node holds heading 0 and carries a floor marker whose id is its position in this list.
layout:
  name: warehouse_b
  map_id: warehouse_b
  floor: {size_m: [20.0, 20.0]}
  walls: {thickness_m: 1.0, height_m: 1.0}
  shelves:
    - {id: S1, center: [3.0, 6.9], size_m: [3.0, 0.6], height_m: 2.5}
    - {id: S2, center: [17.0, 6.9], size_m: [3.0, 0.6], height_m: 2.5}
    - {id: S3, center: [3.0, 10.0], size_m: [3.0, 0.6], height_m: 2.5}
    - {id: S4, center: [17.0, 10.0], size_m: [3.0, 0.6], height_m: 2.5}
    - {id: S5, center: [3.0, 13.1], size_m: [3.0, 0.6], height_m: 2.5}
    - {id: S6, center: [17.0, 13.1], size_m: [3.0, 0.6], height_m: 2.5}
  nodes:
    - {id: P1, position: [8.0, 1.5], description: parking 1}
    - {id: P2, position: [10.0, 1.5], description: parking 2}
    - {id: P3, position: [12.0, 1.5], description: parking 3}
    - {id: SLW, position: [0.75, 3.5], description: south lane west corner}
    - {id: SL1, position: [8.0, 3.5], description: south lane at parking 1}
    - {id: SL2, position: [10.0, 3.5], description: south lane at parking 2}
    - {id: SL3, position: [12.0, 3.5], description: south lane at parking 3}
    - {id: SLE, position: [19.25, 3.5], description: south lane east corner}
    - {id: W0, position: [0.75, 5.6], description: west end of south face of row 1}
    - {id: PW0, position: [3.0, 5.6], description: pick point at the faces of S1}
    - {id: IW0, position: [5.5, 5.6], description: west block inner end of south face of row 1}
    - {id: IE0, position: [14.5, 5.6], description: east block inner end of south face of row 1}
    - {id: PE0, position: [17.0, 5.6], description: pick point at the faces of S2}
    - {id: E0, position: [19.25, 5.6], description: east end of south face of row 1}
    - {id: W1, position: [0.75, 8.45], description: goal 1 - west end of aisle 1}
    - {id: PW1, position: [3.0, 8.45], description: pick point at the faces of S1 and S3}
    - {id: IW1, position: [5.5, 8.45], description: west block inner end of aisle 1}
    - {id: IE1, position: [14.5, 8.45], description: east block inner end of aisle 1}
    - {id: PE1, position: [17.0, 8.45], description: pick point at the faces of S2 and S4}
    - {id: E1, position: [19.25, 8.45], description: goal 3 - east end of aisle 1}
    - {id: W2, position: [0.75, 11.55], description: goal 2 - west end of aisle 2}
    - {id: PW2, position: [3.0, 11.55], description: pick point at the faces of S3 and S5}
    - {id: IW2, position: [5.5, 11.55], description: west block inner end of aisle 2}
    - {id: IE2, position: [14.5, 11.55], description: east block inner end of aisle 2}
    - {id: PE2, position: [17.0, 11.55], description: pick point at the faces of S4 and S6}
    - {id: E2, position: [19.25, 11.55], description: goal 4 - east end of aisle 2}
    - {id: W3, position: [0.75, 14.4], description: west end of north face of row 3}
    - {id: PW3, position: [3.0, 14.4], description: pick point at the faces of S5}
    - {id: IW3, position: [5.5, 14.4], description: west block inner end of north face of row 3}
    - {id: IE3, position: [14.5, 14.4], description: east block inner end of north face of row 3}
    - {id: PE3, position: [17.0, 14.4], description: pick point at the faces of S6}
    - {id: E3, position: [19.25, 14.4], description: east end of north face of row 3}
    - {id: IWM, position: [5.5, 10.0], description: west block inner lane at staging}
    - {id: IEM, position: [14.5, 10.0], description: east block inner lane at staging}
    - {id: C0, position: [10.0, 5.6], description: central lane south}
    - {id: ST, position: [10.0, 10.0], description: goal 5 - staging area}
    - {id: C3, position: [10.0, 14.4], description: central lane north}
  edges:
    - {from: P1, to: SL1}
    - {from: P2, to: SL2}
    - {from: P3, to: SL3}
    - {from: SLW, to: SL1}
    - {from: SL1, to: SL2}
    - {from: SL2, to: SL3}
    - {from: SL3, to: SLE}
    - {from: SLW, to: W0}
    - {from: SLE, to: E0}
    - {from: SL2, to: C0}
    - {from: W0, to: PW0}
    - {from: PW0, to: IW0}
    - {from: IE0, to: PE0}
    - {from: PE0, to: E0}
    - {from: W1, to: PW1}
    - {from: PW1, to: IW1}
    - {from: IE1, to: PE1}
    - {from: PE1, to: E1}
    - {from: W2, to: PW2}
    - {from: PW2, to: IW2}
    - {from: IE2, to: PE2}
    - {from: PE2, to: E2}
    - {from: W3, to: PW3}
    - {from: PW3, to: IW3}
    - {from: IE3, to: PE3}
    - {from: PE3, to: E3}
    - {from: W0, to: W1}
    - {from: W1, to: W2}
    - {from: W2, to: W3}
    - {from: IW0, to: IW1}
    - {from: IW1, to: IWM}
    - {from: IWM, to: IW2}
    - {from: IW2, to: IW3}
    - {from: E0, to: E1}
    - {from: E1, to: E2}
    - {from: E2, to: E3}
    - {from: IE0, to: IE1}
    - {from: IE1, to: IEM}
    - {from: IEM, to: IE2}
    - {from: IE2, to: IE3}
    - {from: IW0, to: C0}
    - {from: C0, to: IE0}
    - {from: IW3, to: C3}
    - {from: C3, to: IE3}
    - {from: C0, to: ST}
    - {from: ST, to: C3}
    - {from: IWM, to: ST}
    - {from: ST, to: IEM}
