"""PyBullet KUKA LWR cube-in-corner simulator with ground-truth contact formations.

The simulation core (scene, controller, labeller, FRI-like sampler) imports no rclpy;
``sim_node`` is the rclpy shell that runs it in real time.
"""
