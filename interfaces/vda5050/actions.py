"""The actionType and errorType strings this project sends and understands.

Standard ones are spelled as in VDA 5050 2.1 §6.8 and §6.10.5; the project's own error types report
faults seen on the vehicle (drives, CAN heartbeats, sensors, e-stop) to the fleet manager.
"""

from __future__ import annotations

# Action types (VDA 5050 §6.8.1)
PICK = "pick"
DROP = "drop"
CANCEL_ORDER = "cancelOrder"
START_PAUSE = "startPause"
STOP_PAUSE = "stopPause"
INIT_POSITION = "initPosition"
FACTSHEET_REQUEST = "factsheetRequest"
STATE_REQUEST = "stateRequest"
# The project's own instant action (declared in the factsheet): leave ESTOP once the e-stop is released.
RESUME = "resume"
# The project's own node action (declared in the factsheet): stand at a swap station while it exchanges the pack.
BATTERY_SWAP = "batterySwap"

# Error types from the spec's order handling (VDA 5050 §6.6.3, §6.6.4)
VALIDATION_ERROR = "validationError"
ORDER_ERROR = "orderError"
ORDER_UPDATE_ERROR = "orderUpdateError"
NO_ORDER_TO_CANCEL = "noOrderToCancel"

# Error types of this project
DRIVE_FAULT = "driveFault"  # a wheel drive is in FAULT or sent an EMCY
HEARTBEAT_LOST = "heartbeatLost"  # a CAN node's heartbeat is overdue
SENSOR_STALE = "sensorStale"  # a sensor frame (IMU, BMS, ...) stopped arriving in time
E_STOP_PRESSED = "eStopPressed"
