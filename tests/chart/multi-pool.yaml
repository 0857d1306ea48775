# Two tasks in two regions, GPU workers in one of them, an Ingress, persistent Redis.
region: eu
gateway:
  replicas: 3
  ingress:
    enabled: true
    className: nginx
    host: teleop.example.org
    tls:
      enabled: true
redis:
  persistence:
    enabled: true
    size: 5Gi
pools:
  - name: lift-eu
    task: lift
    region: eu
    slotsPerWorker: 8
    minWorkers: 2
    maxWorkers: 20
    bufferSlots: 4
    scaleDownDelaySeconds: 300
    resources:
      requests: {cpu: "4", memory: 8Gi}
      limits: {cpu: "8", memory: 16Gi, nvidia.com/gpu: 1}
    nodeSelector:
      nvidia.com/gpu.present: "true"
    tolerations:
      - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
    env:
      - {name: MUJOCO_GL, value: egl}
  - name: lift-us
    task: lift
    region: us
    slotsPerWorker: 8
    minWorkers: 1
    maxWorkers: 10
  - name: stack-eu
    task: stack
    region: eu
    slotsPerWorker: 4
    minWorkers: 0
    maxWorkers: 5
    scaleDownDelaySeconds: 0
