# Default values for the cobalt chart. values.schema.json rejects unknown keys.

# -- Registry and tag shared by the three images; each image can override its repository/tag.
image:
  registry: ghcr.io/cobalt-teleop
  tag: ""          # defaults to the chart's appVersion
  pullPolicy: IfNotPresent
imagePullSecrets: []

# -- Region this installation serves (gateway COBALT_REGION); pools may name any region.
region: local

gateway:
  replicas: 2
  image:
    repository: gateway
    tag: ""
  port: 8765
  # -- Secret holding the token signing key (key `secret`). Empty: the chart creates one and keeps it across upgrades.
  existingSecret: ""
  # -- Task gating policy (TOML, docs/curriculum.md), e.g. '[tasks.lift]\nrequires = [{ task = "eval_pose", min_score = 60 }]'.
  # Empty: no task is gated. Mounted into the gateway as COBALT_GATING_FILE.
  gating: ""
  resources:
    requests: {cpu: 250m, memory: 256Mi}
    limits: {cpu: "2", memory: 1Gi}
  service:
    type: ClusterIP
    port: 8765
    annotations: {}
  ingress:
    enabled: false
    className: ""
    host: cobalt.example.com
    # -- Extra annotations; the WebSocket-friendly nginx ones below are always set.
    annotations: {}
    tls:
      enabled: false
      secretName: ""
  pdb:
    maxUnavailable: 1
  nodeSelector: {}
  tolerations: []
  affinity: {}

operator:
  image:
    repository: operator
    tag: ""
  # -- One replica (see docs/operations.md for running more with kopf peering).
  replicas: 1
  # -- Timer period in seconds: how often each pool's demand is read.
  interval: 5
  logLevel: info
  resources:
    requests: {cpu: 50m, memory: 128Mi}
    limits: {cpu: 500m, memory: 256Mi}
  nodeSelector: {}
  tolerations: []

worker:
  image:
    repository: worker
    tag: ""
  # Busy worker pods (a live session) get a PDB with maxUnavailable 0 and the cluster-autoscaler /
  # Karpenter do-not-evict annotations from the operator; idle ones are free to move.

redis:
  # -- Deploy a single Redis StatefulSet. Set false and give external.url to use your own (or a Redis Cluster).
  enabled: true
  image:
    repository: docker.io/library/redis
    tag: "7.2-alpine"
  persistence:
    enabled: false
    size: 1Gi
    storageClass: ""
  resources:
    requests: {cpu: 100m, memory: 128Mi}
    limits: {cpu: "1", memory: 512Mi}
  auth:
    # -- Require a password (every service and worker uses it). Off only for a trusted, isolated Redis.
    enabled: true
    # -- Secret with key `password`. Empty: the chart creates one (kept across upgrades). For an
    # external Redis give the Secret holding its password.
    existingSecret: ""
  external:
    # -- redis://[:password@]host:6379/0 for one server; with `cluster: true`, any node of a Redis
    # Cluster (redis:// or redis+cluster://). See docs/operations.md "When one Redis is outgrown".
    url: ""
    # -- The external Redis is a Redis Cluster: every service connects with the cluster client.
    cluster: false

# -- Where finished episodes go (docs/data.md, docs/operations.md). Without url or pvc, a worker's
# demos stay on its pod's disk and die with the pod: set one of them in any real cluster.
storage:
  # -- fsspec URL: s3://bucket/prefix (S3, MinIO), gs://bucket/prefix, az://container/prefix.
  url: ""
  # -- Secret whose keys become the workers' environment (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY,
  # AWS_ENDPOINT_URL for MinIO, COBALT_STORAGE_OPTIONS, ...). Leave empty with IRSA/workload identity.
  credentialsSecret: ""
  # -- ServiceAccount for the worker pods (annotated for IRSA / GKE workload identity).
  serviceAccountName: ""
  # -- Existing PersistentVolumeClaim (ReadWriteMany) to store episodes on when there is no object
  # store; mounted at /var/lib/cobalt/store and used as file:///var/lib/cobalt/store unless url is set.
  pvc: ""

# -- One TeleopPool per entry (task x region). Fields as in the TeleopPool CRD.
pools:
  - name: lift-local
    task: lift
    region: local
    slotsPerWorker: 4
    minWorkers: 1
    maxWorkers: 4
    bufferSlots: 2
    scaleDownDelaySeconds: 120
    # -- SIGTERM'd workers keep serving their live sessions this long (then they are killed).
    terminationGracePeriodSeconds: 300
    resources:
      requests: {cpu: "2", memory: 2Gi}
      limits: {cpu: "4", memory: 4Gi}
    nodeSelector: {}
    tolerations: []
    env: []

metrics:
  serviceMonitor:
    # -- Rendered only when the cluster serves monitoring.coreos.com/v1 ServiceMonitor.
    enabled: true
    interval: 15s
    labels: {}
  prometheusRule:
    # -- The alerting rules (files/alerts.yaml), only when the cluster serves monitoring.coreos.com/v1.
    enabled: true
    # -- Labels your Prometheus selects rules by (e.g. release: kube-prometheus-stack).
    labels: {}
  dashboard:
    enabled: true
    # -- Labels the Grafana sidecar picks dashboards up by.
    labels:
      grafana_dashboard: "1"

networkPolicy:
  enabled: true

helmTest:
  image: docker.io/curlimages/curl:8.11.1
