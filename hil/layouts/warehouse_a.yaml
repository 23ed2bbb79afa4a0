# Warehouse A (the training layout of the warehouse-navigation description, ../shared/seeds/002_*):
# Floor 20.0 x 20.0 m, all of it usable: the '1.0 m perimeter walls' of the description are read as walls
# 1.0 m thick (and 1.0 m high) standing outside the floor rectangle, as the loader places every wall.
# Six shelving units 3.0 x 0.8 m, 2.5 m high, in three parallel east-west rows of two: a west block
# (x 1.5..4.5 m) and an east block (x 15.5..18.5 m). Rows 2.8 m apart, so the aisles between shelf
# faces are 2.0 m; the 1.5 m end-of-row clearance is the lane between each row's outer end and the
# wall (its centre line 0.75 m from both). The 11 m between the blocks holds the staging area (ST).
# Lanes run 1.0 m from every shelf face (the MX-1 is 0.6 m wide; its 1.0 m diagonal turns in a 2.0 m
# aisle), along both walls' end-of-row lanes, the blocks' inner ends and a south lane to the parking.
# Five goal points (descriptions 'goal N'): the west and east ends of aisles 1 and 2 and staging.
# Pick points P*k face the shelves of lane k; P1-P3 are parking spots by the south wall.
# Friction: wet1 (mu 0.15, water on sealed concrete) lies across the central lane C0-ST, so every
# run to the staging area crosses it; wet2 (mu 0.15) is a puddle in the north-east corner, off the
# lanes. At 0.15 a Mecanum wheel still carries the MX-1's 0.5 m/s^2 (the rollers allow mu g/sqrt(2)
# = 1.04 m/s^2 straight ahead, 0.74 m/s^2 diagonally); a harder stop or 0.05 would slip.
# Every node holds heading 0 (Mecanum: the vehicle never needs to turn) and carries a floor marker
# whose id is its position in this list.
layout:
  name: warehouse_a
  map_id: warehouse_a
  floor: {size_m: [20.0, 20.0]}
  walls: {thickness_m: 1.0, height_m: 1.0}
  shelves:
    - {id: S1, center: [3.0, 7.2], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S2, center: [17.0, 7.2], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S3, center: [3.0, 10.0], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S4, center: [17.0, 10.0], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S5, center: [3.0, 12.8], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S6, center: [17.0, 12.8], size_m: [3.0, 0.8], height_m: 2.5}
  friction_zones:
    - {id: wet1, min: [9.2, 7.0], max: [10.8, 8.6], friction_coefficient: 0.15}
    - {id: wet2, min: [16.0, 15.8], max: [18.5, 18.2], friction_coefficient: 0.15}
  nodes:
    - {id: P1, position: [8.0, 1.5], description: parking 1}
    - {id: P2, position: [10.0, 1.5], description: parking 2}
    - {id: P3, position: [12.0, 1.5], description: parking 3}
    - {id: SLW, position: [0.75, 3.5], description: south lane west corner}
    - {id: SL1, position: [8.0, 3.5], description: south lane at parking 1}
    - {id: SL2, position: [10.0, 3.5], description: south lane at parking 2}
    - {id: SL3, position: [12.0, 3.5], description: south lane at parking 3}
    - {id: SLE, position: [19.25, 3.5], description: south lane east corner}
    - {id: W0, position: [0.75, 5.8], description: west end of south face of row 1}
    - {id: PW0, position: [3.0, 5.8], description: pick point at the faces of S1}
    - {id: IW0, position: [5.5, 5.8], description: west block inner end of south face of row 1}
    - {id: IE0, position: [14.5, 5.8], description: east block inner end of south face of row 1}
    - {id: PE0, position: [17.0, 5.8], description: pick point at the faces of S2}
    - {id: E0, position: [19.25, 5.8], description: east end of south face of row 1}
    - {id: W1, position: [0.75, 8.6], description: goal 1 - west end of aisle 1}
    - {id: PW1, position: [3.0, 8.6], description: pick point at the faces of S1 and S3}
    - {id: IW1, position: [5.5, 8.6], description: west block inner end of aisle 1}
    - {id: IE1, position: [14.5, 8.6], description: east block inner end of aisle 1}
    - {id: PE1, position: [17.0, 8.6], description: pick point at the faces of S2 and S4}
    - {id: E1, position: [19.25, 8.6], description: goal 3 - east end of aisle 1}
    - {id: W2, position: [0.75, 11.4], description: goal 2 - west end of aisle 2}
    - {id: PW2, position: [3.0, 11.4], description: pick point at the faces of S3 and S5}
    - {id: IW2, position: [5.5, 11.4], description: west block inner end of aisle 2}
    - {id: IE2, position: [14.5, 11.4], description: east block inner end of aisle 2}
    - {id: PE2, position: [17.0, 11.4], description: pick point at the faces of S4 and S6}
    - {id: E2, position: [19.25, 11.4], description: goal 4 - east end of aisle 2}
    - {id: W3, position: [0.75, 14.2], description: west end of north face of row 3}
    - {id: PW3, position: [3.0, 14.2], description: pick point at the faces of S5}
    - {id: IW3, position: [5.5, 14.2], description: west block inner end of north face of row 3}
    - {id: IE3, position: [14.5, 14.2], description: east block inner end of north face of row 3}
    - {id: PE3, position: [17.0, 14.2], description: pick point at the faces of S6}
    - {id: E3, position: [19.25, 14.2], description: east end of north face of row 3}
    - {id: IWM, position: [5.5, 10.0], description: west block inner lane at staging}
    - {id: IEM, position: [14.5, 10.0], description: east block inner lane at staging}
    - {id: C0, position: [10.0, 5.8], description: central lane south}
    - {id: ST, position: [10.0, 10.0], description: goal 5 - staging area}
    - {id: C3, position: [10.0, 14.2], description: central lane north}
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
