# A small warehouse: 16 m x 10 m, four shelving units in two rows, three east-west aisles (A, B, C)
# joined by three cross aisles (columns 1, 3, 5). Pick faces are the nodes in front of the shelves
# (columns 2 and 4); P1 and P2 are parking spots by the south wall.
layout:
  name: small_warehouse
  map_id: small_warehouse
  floor: {size_m: [16.0, 10.0]}
  walls: {thickness_m: 0.2, height_m: 1.0}
  shelves:
    - {id: S1, center: [4.0, 3.5], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S2, center: [12.0, 3.5], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S3, center: [4.0, 6.5], size_m: [3.0, 0.8], height_m: 2.5}
    - {id: S4, center: [12.0, 6.5], size_m: [3.0, 0.8], height_m: 2.5}
  nodes:
    - {id: P1, position: [1.5, 0.9], description: parking west}
    - {id: P2, position: [14.5, 0.9], description: parking east}
    - {id: A1, position: [1.5, 2.0]}
    - {id: A2, position: [4.0, 2.0], description: S1 south face}
    - {id: A3, position: [8.0, 2.0]}
    - {id: A4, position: [12.0, 2.0], description: S2 south face}
    - {id: A5, position: [14.5, 2.0]}
    - {id: B1, position: [1.5, 5.0]}
    - {id: B2, position: [4.0, 5.0], description: between S1 and S3}
    - {id: B3, position: [8.0, 5.0]}
    - {id: B4, position: [12.0, 5.0], description: between S2 and S4}
    - {id: B5, position: [14.5, 5.0]}
    - {id: C1, position: [1.5, 8.0]}
    - {id: C2, position: [4.0, 8.0], description: S3 north face}
    - {id: C3, position: [8.0, 8.0]}
    - {id: C4, position: [12.0, 8.0], description: S4 north face}
    - {id: C5, position: [14.5, 8.0]}
  edges:
    - {from: P1, to: A1}
    - {from: P2, to: A5}
    - {from: A1, to: A2}
    - {from: A2, to: A3}
    - {from: A3, to: A4}
    - {from: A4, to: A5}
    - {from: B1, to: B2}
    - {from: B2, to: B3}
    - {from: B3, to: B4}
    - {from: B4, to: B5}
    - {from: C1, to: C2}
    - {from: C2, to: C3}
    - {from: C3, to: C4}
    - {from: C4, to: C5}
    - {from: A1, to: B1}
    - {from: B1, to: C1}
    - {from: A3, to: B3}
    - {from: B3, to: C3}
    - {from: A5, to: B5}
    - {from: B5, to: C5}
