"""The far side of the CAN bus: a PyBullet plant (warehouse, chassis, Mecanum wheel forces, contacts,
ground truth) and the simulated firmware of every CAN node of an AGV."""
