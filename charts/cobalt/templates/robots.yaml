{{- /*
Robot stations (docs/robot.md): each a pool of one slot bound to one physical arm, served by one
`python -m worker.robot` pod pinned to the node wired to the arm. Not a TeleopPool: there is nothing
to scale (one arm, one worker), and never two workers on one arm (replicas 1, Recreate). The worker
registers its pool in Redis itself, so the gateway assigns, queues and re-homes its operators as for
any pool. hostNetwork: libfranka's 1 kHz UDP state stream is sent to the address the control
connection came from, which a pod network's NAT breaks. The image needs franky: build the worker image
with `--build-arg EXTRAS=robot` and give it as `image`. Its demos go where the pools' workers' go
(.Values.storage: url or pvc, credentialsSecret, serviceAccountName), as the operator renders them.
*/ -}}
{{- range $i, $r := .Values.robots }}
{{- if $i }}
---
{{- end }}
{{- $name := printf "%s-robot-%s" (include "cobalt.fullname" $) $r.name | trunc 63 | trimSuffix "-" }}
{{- $camera := $r.camera | default "off" }}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" $ | nindent 4 }}
    app.kubernetes.io/name: cobalt-robot
    app.kubernetes.io/component: robot
    cobalt.dev/station: {{ $r.station | quote }}
spec:
  replicas: 1
  strategy:
    type: Recreate  # the old worker lets go of the arm before the new one connects
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "robot") | nindent 6 }}
      cobalt.dev/station: {{ $r.station | quote }}
  template:
    metadata:
      labels:
        {{- include "cobalt.selector" (dict "ctx" $ "component" "robot") | nindent 8 }}
        cobalt.dev/station: {{ $r.station | quote }}
    spec:
      hostNetwork: true
      dnsPolicy: ClusterFirstWithHostNet
      nodeSelector:
        kubernetes.io/hostname: {{ required (printf "robots[%d].node: the node wired to the arm" $i) $r.node | quote }}
      {{- with $r.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      automountServiceAccountToken: false
      {{- with $.Values.storage.serviceAccountName }}
      serviceAccountName: {{ . | quote }}  # IRSA / workload identity for storage.url, as the pools' workers
      {{- end }}
      securityContext:
        {{- include "cobalt.podSecurityContext" $ | nindent 8 }}
        {{- with $r.supplementalGroups }}
        supplementalGroups: {{ toJson . }}
        {{- end }}
      terminationGracePeriodSeconds: 30  # the worker stops the arm first, then leaves the registry
      containers:
        - name: robot
          image: {{ $r.image | default (include "cobalt.image" (dict "ctx" $ "image" $.Values.worker.image)) | quote }}
          imagePullPolicy: {{ $.Values.image.pullPolicy }}
          command: ["python", "-m", "worker.robot"]
          args:
            - --station={{ $r.station }}
            - --region={{ $r.region | default $.Values.region }}
            - --driver={{ $r.driver | default "franka" }}
            - --robot-host={{ required (printf "robots[%d].robotHost: the arm's FCI address" $i) $r.robotHost }}
            - --dynamics={{ $r.dynamics | default 0.15 }}
            - --camera={{ $camera }}
            - --camera-size={{ $r.cameraSize | default "256x256" }}
            - --metrics-port={{ $r.metricsPort | default 9110 }}  # host network: clear of node-exporter's 9100
            {{- if $r.realtime }}
            - --realtime
            {{- end }}
          env:
            - name: COBALT_REDIS_URL
              value: {{ include "cobalt.redisUrl" $ | quote }}
            {{- include "cobalt.redisPasswordEnv" $ | nindent 12 }}
            - name: COBALT_ROBOT_LIMITS
              value: {{ $r.limits | default dict | toJson | quote }}
            - name: COBALT_DATA_DIR
              value: /var/lib/cobalt/data
            {{- with $.Values.storage }}
            {{- if or .url .pvc }}
            # The simulation workers' sink (the operator's storage_volumes): one object per episode.
            - name: COBALT_STORAGE_URL
              value: {{ .url | default "file:///var/lib/cobalt/store" | quote }}
            {{- end }}
            {{- end }}
            - name: COBALT_POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            {{- with $r.env }}
            {{- toYaml . | nindent 12 }}
            {{- end }}
          {{- with $.Values.storage.credentialsSecret }}
          envFrom:
            - secretRef: {name: {{ . | quote }}}  # AWS_ACCESS_KEY_ID, AWS_ENDPOINT_URL, COBALT_STORAGE_OPTIONS, ...
          {{- end }}
          {{- with $r.resources }}
          resources:
            {{- toYaml . | nindent 12 }}
          {{- end }}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
              {{- if $r.realtime }}
              add: ["SYS_NICE"]  # libfranka's control thread asks for real-time priority
              {{- end }}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
            - {name: data, mountPath: /var/lib/cobalt}
            {{- if $.Values.storage.pvc }}
            - {name: store, mountPath: /var/lib/cobalt/store}
            {{- end }}
            {{- if hasPrefix "/dev/" $camera }}
            - {name: camera, mountPath: {{ $camera | quote }}}
            {{- end }}
      volumes:
        - {name: tmp, emptyDir: {}}
        {{- if $r.dataHostPath }}
        # The journals (and, without storage.url or .pvc, the demos) stay on the robot's host: an
        # episode whose upload has not yet succeeded survives the pod.
        - name: data
          hostPath: {path: {{ $r.dataHostPath | quote }}, type: DirectoryOrCreate}
        {{- else }}
        - {name: data, emptyDir: {}}  # lost with the pod: set dataHostPath on a real station
        {{- end }}
        {{- with $.Values.storage.pvc }}
        - name: store
          persistentVolumeClaim: {claimName: {{ . | quote }}}
        {{- end }}
        {{- if hasPrefix "/dev/" $camera }}
        # The V4L2 device; the pod reads it through supplementalGroups (the host's `video` group id).
        - name: camera
          hostPath: {path: {{ $camera | quote }}, type: CharDevice}
        {{- end }}
{{- end }}
