# Example values for GPU nodes: `helm install r charts/cobalt -f charts/cobalt/values-gpu.yaml`.
# One pool per task and region; region is placement here, not only a label: its workers are
# required on GPU nodes of that region's zones and spread over them. See docs/operations.md
# "Deploy on a GPU cluster" and docs/benchmarks.md for how many slots one GPU holds.
image:
  registry: registry.example.com/cobalt   # where you pushed the three images (docker/*.Dockerfile)
pools:
  - name: lift-eu
    task: lift
    region: eu
    slotsPerWorker: 14                    # measured: one worker sustains 14 video sessions at 128x128
    minWorkers: 1
    maxWorkers: 8
    bufferSlots: 4
    scaleDownDelaySeconds: 300
    terminationGracePeriodSeconds: 900    # a draining GPU worker finishes its sessions first
    runtimeClassName: nvidia
    priorityClassName: cobalt-workers     # create it: a preemptible class below your serving pods
    resources:
      requests: {cpu: "4", memory: 8Gi}
      limits: {memory: 16Gi, nvidia.com/gpu: 1}
    tolerations:
      - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
    env:                                  # the worker image sets these too (docs/operations.md, GPU nodes)
      - {name: MUJOCO_GL, value: egl}
      - {name: NVIDIA_DRIVER_CAPABILITIES, value: "graphics,compute,utility,video"}
    affinity:
      nodeAffinity:
        requiredDuringSchedulingIgnoredDuringExecution:
          nodeSelectorTerms:
            - matchExpressions:
                - {key: topology.kubernetes.io/region, operator: In, values: [europe-west4]}
                - {key: nvidia.com/gpu.present, operator: In, values: ["true"]}
    topologySpreadConstraints:
      - maxSkew: 1
        topologyKey: topology.kubernetes.io/zone
        whenUnsatisfiable: ScheduleAnyway
        labelSelector:
          matchLabels: {cobalt.dev/pool: lift-eu}
