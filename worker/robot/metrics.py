"""Prometheus metrics a robot station adds to the worker's (tick time, overruns and slots used are the
worker's own, `worker.metrics`): base units, labels task and region only."""

from prometheus_client import Counter, Histogram

ESTOPS = Counter(
    "cobalt_robot_estops_total", "Emergency stops applied by the robot worker", ["task", "region"]
)
FAULTS = Counter(
    "cobalt_robot_faults_total", "Driver faults (reflexes, user stops, lost arm)", ["task", "region"]
)
HELD = Counter(
    "cobalt_robot_held_cycles_total",
    "Attached control cycles in which the arm was held (estop, fault, stale command or video, Redis lost)",
    ["task", "region"],
)
APPLY_SECONDS = Histogram(
    "cobalt_robot_apply_seconds",
    "Command received by the gateway -> its target handed to the driver",
    ["task", "region"],
    buckets=(0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0),
)
