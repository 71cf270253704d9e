"""The names a recording accepts, in a module that imports nothing heavy, so that
configurations and command lines check them without loading the simulator."""

#: where keyframes come from: the expert's own waypoints, or PerAct's stop-and-gripper rule
KEYFRAME_SOURCES = ("waypoints", "heuristic")
#: how a demo's variation is chosen: the one its seed draws, or seed % count
VARIATION_ORDERS = ("drawn", "cycled")
