# The full SGNav loop: one simulated vehicle, one grounding server, one control client.
# `sgnav up --config services/deploy/loop.yaml` runs it as processes on loopback; docker-compose.yml runs the same
# commands in containers (tests/test_deploy_compose.py checks that they agree).
vehicle: asv0
task: 1
layout: A
distractors: none
seed: 7
description: "Go to the magenta target point."
mode: lockstep
rate_hz: 10
backend: lite
method: sgnav
policy_seed: 0
camera_width: 640
camera_height: 480
encoding: rgb8
refresh_every: 5
safe_stop_after_s: 3.0
grounding_port: 8000
zenoh_port: 7447
# true: the simulator also publishes its camera, odometry, episode and grounding results as ROS 2 messages
# and takes Twist on the zenoh-bridge-ros2dds keys (asv0/camera/image_raw, asv0/odom, asv0/cmd_vel, ...).
ros2: false
