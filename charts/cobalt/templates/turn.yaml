{{- if .Values.turn.enabled }}
{{- $name := printf "%s-turn" (include "cobalt.fullname" .) }}
{{- $host := required "turn.host is required when turn.enabled (the address browsers reach TURN at)" .Values.turn.host }}
{{- if gt (int .Values.turn.relayPortMin) (int .Values.turn.relayPortMax) }}
{{- fail "turn.relayPortMin must not exceed turn.relayPortMax" }}
{{- end }}
{{- if not .Values.turn.existingSecret }}
{{- $old := lookup "v1" "Secret" .Release.Namespace $name }}
apiVersion: v1
kind: Secret
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/resource-policy: keep
type: Opaque
data:
  # TURN REST shared secret: coturn checks, the gateway mints per-browser credentials with it
  secret: {{ if $old }}{{ index $old.data "secret" }}{{ else }}{{ randAlphaNum 48 | b64enc }}{{ end }}
---
{{- end }}
# One TURN pod per Service: an allocation and its relay port must land on the same coturn process.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 4 }}
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "cobalt.labels" . | nindent 8 }}
        {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 8 }}
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65534  # the coturn image's nobody
        runAsGroup: 65534
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: turn
          image: {{ printf "%s:%s" .Values.turn.image.repository .Values.turn.image.tag }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          env:
            - name: TURN_SECRET
              valueFrom:
                secretKeyRef: {name: {{ include "cobalt.turnSecret" . }}, key: secret}
            - name: POD_IP
              valueFrom:
                fieldRef: {fieldPath: status.podIP}
          # tests/browser/test_turn.py runs Debian's turnserver with exactly these arguments.
          args:
            - -n  # no configuration file: everything is here
            - --listening-port={{ .Values.turn.port }}
            - --min-port={{ .Values.turn.relayPortMin }}
            - --max-port={{ .Values.turn.relayPortMax }}
            - --realm={{ .Values.turn.realm }}
            - --use-auth-secret  # TURN REST credentials (the gateway's /ice.json mints them)
            - --static-auth-secret=$(TURN_SECRET)
            - --fingerprint
            - --no-cli
            - --no-tls
            - --no-dtls
            - --no-multicast-peers
            - --pidfile=/tmp/turnserver.pid
            - --db=/tmp/turndb  # its (unused: REST credentials) SQLite file, off the read-only root
            - --log-file=stdout
            {{- with .Values.turn.externalIP }}
            - --external-ip={{ . }}/$(POD_IP)
            {{- end }}
          ports:
            - {name: turn-udp, containerPort: {{ .Values.turn.port }}, protocol: UDP}
            - {name: turn-tcp, containerPort: {{ .Values.turn.port }}, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: turn-tcp}
            periodSeconds: 10
          livenessProbe:
            tcpSocket: {port: turn-tcp}
            initialDelaySeconds: 10
            periodSeconds: 20
          resources:
            {{- toYaml .Values.turn.resources | nindent 12 }}
          securityContext:
            {{- include "cobalt.containerSecurityContext" . | nindent 12 }}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {sizeLimit: 16Mi}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 4 }}
  {{- with .Values.turn.service.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
spec:
  type: {{ .Values.turn.service.type }}
  {{- if ne .Values.turn.service.type "ClusterIP" }}
  externalTrafficPolicy: Local  # no SNAT: coturn sees the browser's own address
  {{- end }}
  selector:
    {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 4 }}
  ports:
    - {name: turn-udp, port: {{ .Values.turn.port }}, targetPort: {{ .Values.turn.port }}, protocol: UDP}
    - {name: turn-tcp, port: {{ .Values.turn.port }}, targetPort: {{ .Values.turn.port }}, protocol: TCP}
    {{- range $p := untilStep (int .Values.turn.relayPortMin) (int (add1 .Values.turn.relayPortMax)) 1 }}
    - {name: relay-{{ $p }}, port: {{ $p }}, targetPort: {{ $p }}, protocol: UDP}
    {{- end }}
{{- end }}
