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
  # -- User study definition (TOML, docs/study.md). Empty: no study mode. Mounted as COBALT_STUDY_FILE.
  study: ""
  # -- STUN/TURN servers for WebRTC ({urls, username?, credential?}), given to browsers (/ice.json) and
  # used by the gateway's own media peer. turn.enabled adds the in-chart TURN server with minted credentials.
  iceServers: []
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

# -- Robot stations (docs/robot.md): each is a pool of one slot (`task` = station) served by one
# robot worker pod on the node wired to the arm (hostNetwork, nodeSelector kubernetes.io/hostname).
# Fields: name (DNS label), station (the pool's task name), region (default: .region), driver
# (franka), robotHost (the arm's FCI address), node (the node's kubernetes.io/hostname), camera (off,
# synthetic or a V4L2 device such as /dev/video0, mounted from the host), cameraSize (WxH),
# supplementalGroups (e.g. [44], the host's video group, to read the camera), dynamics (franky's
# factor, 0.15), realtime (require a real-time kernel; adds CAP_SYS_NICE), limits (RobotLimits
# overrides: workspace box, speeds, stale windows), dataHostPath (a host directory for the journals,
# and the demos too without storage.url/pvc; else an emptyDir; the demos go to `storage` as the pools'), hostCIDR (the node's address as Redis sees it, e.g. 10.0.3.7/32: admitted by
# Redis' NetworkPolicy, as a host-network pod is no pod to a podSelector), metricsPort (9110),
# image (a worker image built with `--build-arg EXTRAS=robot`: it needs franky), resources,
# tolerations, env. The data directory on the host must be writable by uid 10001.
robots: []
#  - name: lab1
#    station: franka-lab1
#    robotHost: 172.16.0.2
#    node: robot-ws-1
#    image: registry.example.com/cobalt/worker-robot:0.1.0
#    hostCIDR: 10.0.3.7/32
#    camera: /dev/video0
#    supplementalGroups: [44]
#    realtime: true
#    dataHostPath: /var/lib/cobalt-robot
#    limits: {workspace_min: [0.35, -0.25, 0.12], workspace_max: [0.65, 0.25, 0.5]}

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

# -- NetworkPolicies with ingress and egress rules for every pod of the release (works under
# default-deny in both directions). docs/operations.md "Network policies".
networkPolicy:
  enabled: true
  # -- Where cluster DNS runs: every pod may send it UDP/TCP 53.
  dns:
    namespaceSelector:
      matchLabels: {kubernetes.io/metadata.name: kube-system}
    podSelector:
      matchLabels: {k8s-app: kube-dns}
  # -- The Kubernetes API server, for the operator. Empty cidrs: any address on these ports
  # (`kubectl get endpoints kubernetes` shows the addresses to pin).
  apiServer:
    cidrs: []
    ports: [443, 6443]
  # -- Object storage (storage.url), for workers. Empty cidrs: any address on these ports (add 9000 for MinIO).
  storage:
    cidrs: []
    ports: [443]
  # -- An external Redis or Redis Cluster (redis.enabled=false): its nodes' addresses and client ports.
  externalRedis:
    cidrs: []
    ports: [6379]
  # -- WebRTC media straight between gateways and browsers (UDP, any port), to and from these CIDRs.
  # Empty: media only through the chart's TURN server (turn.enabled).
  media:
    cidrs: ["0.0.0.0/0"]

# -- An in-cluster TURN server (coturn) for browsers outside the cluster: docs/operations.md "Video
# from outside the cluster". The gateway hands each browser short-lived credentials for it.
turn:
  enabled: false
  image:
    repository: docker.io/coturn/coturn
    tag: "4.6.3"
  # -- The address browsers reach it at (the Service's external DNS name or IP). Required when enabled.
  host: ""
  # -- The public IP behind `host`, when the pod sees another one (a LoadBalancer): coturn then
  # advertises it in relay candidates (--external-ip).
  externalIP: ""
  port: 3478
  # -- UDP relay ports, one per relayed session; each is a Service port, so keep the range small.
  relayPortMin: 49160
  relayPortMax: 49179
  realm: cobalt
  # -- Secret with key `secret`: the TURN REST shared secret. Empty: the chart creates one (kept).
  existingSecret: ""
  # -- Lifetime of the credentials the gateway mints for each browser (/ice.json).
  credentialTTLSeconds: 3600
  service:
    type: LoadBalancer
    annotations: {}
  resources:
    requests: {cpu: 100m, memory: 64Mi}
    limits: {cpu: "1", memory: 256Mi}

helmTest:
  image: docker.io/curlimages/curl:8.11.1
  # -- How long the platform check retries while workers start before it fails.
  timeoutSeconds: 180
