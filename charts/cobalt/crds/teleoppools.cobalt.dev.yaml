# TeleopPool: one pool of simulation workers for one task in one region. The cobalt operator owns
# a worker Deployment per pool and scales it with demand (docs/operations.md).
apiVersion: apiextensions.k8s.io/v1
kind: CustomResourceDefinition
metadata:
  name: teleoppools.cobalt.dev
spec:
  group: cobalt.dev
  scope: Namespaced
  names:
    kind: TeleopPool
    listKind: TeleopPoolList
    plural: teleoppools
    singular: teleoppool
    shortNames: [tpool]
  versions:
    - name: v1alpha1
      served: true
      storage: true
      subresources:
        status: {}
      additionalPrinterColumns:
        - {name: Task, type: string, jsonPath: .spec.task}
        - {name: Region, type: string, jsonPath: .spec.region}
        - {name: Desired, type: integer, jsonPath: .status.desiredWorkers}
        - {name: Workers, type: integer, jsonPath: .status.workers}
        - {name: Running, type: integer, jsonPath: .status.runningWorkers}
        - {name: Registered, type: integer, jsonPath: .status.readyWorkers}
        - {name: Used, type: integer, jsonPath: .status.slotsUsed}
        - {name: Queued, type: integer, jsonPath: .status.queued}
        - {name: Reason, type: string, jsonPath: .status.lastScaleReason}
        - {name: Age, type: date, jsonPath: .metadata.creationTimestamp}
      schema:
        openAPIV3Schema:
          type: object
          required: [spec]
          properties:
            apiVersion: {type: string}
            kind: {type: string}
            metadata: {type: object}
            spec:
              type: object
              required: [task, region]
              x-kubernetes-validations:
                - rule: "self.minWorkers <= self.maxWorkers"
                  message: minWorkers must not exceed maxWorkers
              properties:
                task:
                  type: string
                  description: Task the workers simulate (a worker `--task`).
                  pattern: "^[a-z0-9][a-z0-9_-]{0,62}$"
                  x-kubernetes-validations:
                    - {rule: "self == oldSelf", message: task is immutable}
                region:
                  type: string
                  description: Region the pool serves (a worker `--region`).
                  pattern: "^[a-z0-9][a-z0-9_-]{0,62}$"
                  x-kubernetes-validations:
                    - {rule: "self == oldSelf", message: region is immutable}
                slotsPerWorker:
                  type: integer
                  description: Environment slots (concurrent sessions) per worker process.
                  minimum: 1
                  maximum: 256
                  default: 4
                minWorkers:
                  type: integer
                  minimum: 0
                  maximum: 1000
                  default: 1
                maxWorkers:
                  type: integer
                  minimum: 0
                  maximum: 1000
                  default: 10
                bufferSlots:
                  type: integer
                  description: Free slots kept ready so a new user starts without waiting for a pod.
                  minimum: 0
                  maximum: 10000
                  default: 0
                scaleDownDelaySeconds:
                  type: integer
                  description: Demand must stay below the current size this long before idle workers go.
                  minimum: 0
                  maximum: 86400
                  default: 120
                template:
                  type: object
                  description: The worker pod template.
                  default: {}
                  properties:
                    image:
                      type: string
                      minLength: 1
                      default: ghcr.io/cobalt-teleop/worker:0.1.0
                    imagePullPolicy:
                      type: string
                      enum: [Always, IfNotPresent, Never]
                      default: IfNotPresent
                    resources:
                      type: object
                      properties:
                        limits:
                          type: object
                          additionalProperties:
                            anyOf: [{type: integer}, {type: string}]
                            x-kubernetes-int-or-string: true
                        requests:
                          type: object
                          additionalProperties:
                            anyOf: [{type: integer}, {type: string}]
                            x-kubernetes-int-or-string: true
                    nodeSelector:
                      type: object
                      additionalProperties: {type: string}
                    tolerations:
                      type: array
                      items:
                        type: object
                        properties:
                          key: {type: string}
                          operator: {type: string, enum: [Exists, Equal]}
                          value: {type: string}
                          effect: {type: string, enum: [NoSchedule, PreferNoSchedule, NoExecute]}
                          tolerationSeconds: {type: integer}
                    env:
                      type: array
                      items:
                        type: object
                        required: [name]
                        properties:
                          name: {type: string, minLength: 1}
                          value: {type: string}
                          valueFrom:
                            type: object
                            x-kubernetes-preserve-unknown-fields: true
                    serviceAccountName: {type: string}
                    storage:
                      type: object
                      description: Durable storage of finished episodes (docs/data.md).
                      properties:
                        url: {type: string, description: "fsspec URL, e.g. s3://bucket/prefix"}
                        credentialsSecret: {type: string, description: Secret whose keys become the worker env}
                        pvc: {type: string, description: PVC mounted at /var/lib/cobalt/store (file:// store)}
                    priorityClassName: {type: string}
                    runtimeClassName: {type: string, description: "e.g. nvidia (the GPU container runtime)"}
                    affinity:
                      type: object
                      description: Pod affinity (e.g. GPU node pools of the pool's region).
                      x-kubernetes-preserve-unknown-fields: true
                    topologySpreadConstraints:
                      type: array
                      items:
                        type: object
                        x-kubernetes-preserve-unknown-fields: true
                    terminationGracePeriodSeconds:
                      type: integer
                      minimum: 0
                      maximum: 86400
                      default: 300
            status:
              type: object
              properties:
                workers: {type: integer, description: Worker replicas the pool asks for now (Deployment spec).}
                runningWorkers: {type: integer, description: Worker pods Ready now (Pending GPU pods are not).}
                readyWorkers: {type: integer, description: Workers registered and heartbeating in Redis.}
                slotsTotal: {type: integer}
                slotsUsed: {type: integer}
                queued: {type: integer}
                desiredWorkers: {type: integer}
                lastScaleTime: {type: string, format: date-time}
                lastScaleReason: {type: string}
                conditions:
                  type: array
                  items:
                    type: object
                    required: [type, status]
                    properties:
                      type: {type: string}
                      status: {type: string, enum: ["True", "False", "Unknown"]}
                      reason: {type: string}
                      message: {type: string}
                      lastTransitionTime: {type: string, format: date-time}
              x-kubernetes-preserve-unknown-fields: true
