"""The CAN contract of one AGV: the wheel drives' CiA 402 object dictionary (wheel_drive.eds), the
sensor frames (sensors.dbc), node ids, COB-IDs and PDO layouts."""
