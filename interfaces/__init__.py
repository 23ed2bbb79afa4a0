"""Contracts shared by every part of agv-stack: CAN layout, VDA 5050 messages, layouts, vehicle
description, rate groups and the transport seams. Nothing here knows about physics or control."""
