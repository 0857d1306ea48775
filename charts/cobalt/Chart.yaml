apiVersion: v2
name: cobalt
description: Cobalt cloud teleoperation - gateway, Redis, and the operator that scales simulation workers per task and region
type: application
version: 0.1.0
appVersion: "0.1.0"
kubeVersion: ">=1.25.0-0"
keywords: [teleoperation, robotics, mujoco, kopf, autoscaling]
home: https://github.com/cobalt-teleop/cobalt
sources:
  - https://github.com/cobalt-teleop/cobalt
maintainers:
  - name: Cobalt maintainers
icon: https://raw.githubusercontent.com/cobalt-teleop/cobalt/main/docs/logo.svg
