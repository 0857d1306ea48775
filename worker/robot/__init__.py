"""Real robots: a worker that owns one slot bound to one physical arm through a driver.

`core` is the pure control cycle with the safety gates, `limits` the station's limits and the
bounded-acceleration tracker, `driver` the interface an arm implements, `franka` the first driver
(franky), `camera` the station's video, `service` the shell that runs the cycle between Redis, the
driver and the camera, and `simulator` a franky-sim station for tests and demos. See docs/robot.md.
"""
