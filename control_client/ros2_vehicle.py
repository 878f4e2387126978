"""Driving a ROS 2 vehicle (``sgnav control run --ros2``): the policy's ``o_env`` from its odometry.

A ROS 2 vehicle behind zenoh-bridge-ros2dds gives ``nav_msgs/Odometry`` (pose, body twist) but no range
beams; :func:`o_env_from_odometry` builds the environment observation the policy was trained on
(``sim_service.sensors`` layout) from the odometry's surge, sway and yaw rate and the last command,
with every beam at its maximum range (nothing sensed). The translation itself is
``services.ros2_bridge.control_bridge``.
"""

from __future__ import annotations

from services.contract import Command, VehicleState


def o_env_from_odometry(state: VehicleState, last_command: Command | None) -> list[float]:
    """``o_env`` of a ROS 2 vehicle's state: motion from its odometry, previous action, clear beams."""
    import numpy as np

    from sim_service.dynamics import VesselParams
    from sim_service.sensors import N_BEAMS, SensorConfig, build_o_env

    vessel, sensor = VesselParams(), SensorConfig()
    previous = (last_command.delta, last_command.v_cmd) if last_command is not None else (0.0, 0.0)
    o_env = build_o_env(
        state.surge_mps,
        state.sway_mps,
        state.yaw_rate_rps,
        previous,
        np.full(N_BEAMS, sensor.max_range_m),
        vessel.max_speed_mps,
        vessel.max_yaw_rate_rps,
        sensor.max_range_m,
    )
    return [float(v) for v in o_env]
