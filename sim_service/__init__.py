"""Harbour simulator: port world as data, ASV dynamics, onboard camera, gymnasium env, Zenoh service."""
