"""feddpr_bridge: a trained policy's actions to a real autopilot's setpoints, and back.

The core (``frames``, ``safety``, ``bridge``, ``stacks``, ``px4``, ``emulator``) is ROS-free;
``bridge_node`` and ``emulator_node`` are thin adapters over it.
"""
