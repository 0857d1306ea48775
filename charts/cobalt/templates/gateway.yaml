{{- $name := printf "%s-gateway" (include "cobalt.fullname" .) }}
{{- if not .Values.gateway.existingSecret }}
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
  # kept across upgrades: rotating it would invalidate every issued token
  secret: {{ if $old }}{{ index $old.data "secret" }}{{ else }}{{ randAlphaNum 48 | b64enc }}{{ end }}
---
{{- end }}
{{- if .Values.gateway.gating }}
apiVersion: v1
kind: ConfigMap
metadata:
  name: {{ $name }}-gating
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
data:
  gating.toml: {{ .Values.gateway.gating | quote }}
---
{{- end }}
{{- if .Values.gateway.study }}
apiVersion: v1
kind: ConfigMap
metadata:
  name: {{ $name }}-study
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
data:
  study.toml: {{ .Values.gateway.study | quote }}
---
{{- end }}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 4 }}
spec:
  replicas: {{ .Values.gateway.replicas }}
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "cobalt.labels" . | nindent 8 }}
        {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 8 }}
    spec:
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      automountServiceAccountToken: false
      securityContext:
        {{- include "cobalt.podSecurityContext" . | nindent 8 }}
      # WebSocket sessions get time to move when a gateway pod goes
      terminationGracePeriodSeconds: 60
      containers:
        - name: gateway
          image: {{ include "cobalt.image" (dict "ctx" $ "image" .Values.gateway.image) }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          env:
            - name: COBALT_REDIS_URL
              value: {{ include "cobalt.redisUrl" . | quote }}
            {{- include "cobalt.redisPasswordEnv" . | nindent 12 }}
            - name: COBALT_REGION
              value: {{ .Values.region | quote }}
            - name: COBALT_SECRET
              valueFrom:
                secretKeyRef:
                  name: {{ include "cobalt.gatewaySecret" . }}
                  key: secret
            - name: COBALT_ICE_SERVERS
              value: {{ .Values.gateway.iceServers | toJson | quote }}
            {{- if .Values.turn.enabled }}
            # the in-chart TURN server: every browser (and media peer) gets credentials minted for it
            - name: COBALT_TURN_URLS
              value: {{ printf "turn:%s:%d?transport=udp,turn:%s:%d?transport=tcp" .Values.turn.host (int .Values.turn.port) .Values.turn.host (int .Values.turn.port) | quote }}
            - name: COBALT_TURN_SECRET
              valueFrom:
                secretKeyRef: {name: {{ include "cobalt.turnSecret" . }}, key: secret}
            - name: COBALT_TURN_TTL_S
              value: {{ .Values.turn.credentialTTLSeconds | quote }}
            {{- end }}
            {{- if .Values.gateway.gating }}
            - name: COBALT_GATING_FILE
              value: /etc/cobalt/gating/gating.toml
            {{- end }}
            {{- if .Values.gateway.study }}
            - name: COBALT_STUDY_FILE
              value: /etc/cobalt/study/study.toml
            {{- end }}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}  # the root filesystem is read-only
            {{- if .Values.gateway.gating }}
            - {name: gating, mountPath: /etc/cobalt/gating, readOnly: true}
            {{- end }}
            {{- if .Values.gateway.study }}
            - {name: study, mountPath: /etc/cobalt/study, readOnly: true}
            {{- end }}
          ports:
            - {name: http, containerPort: {{ .Values.gateway.port }}, protocol: TCP}
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
          livenessProbe:  # /livez never asks Redis: a Redis outage makes gateways unready, not restarted
            httpGet: {path: /livez, port: http}
            initialDelaySeconds: 10
            periodSeconds: 15
          resources:
            {{- toYaml .Values.gateway.resources | nindent 12 }}
          securityContext:
            {{- include "cobalt.containerSecurityContext" . | nindent 12 }}
      volumes:
        - name: tmp
          emptyDir: {sizeLimit: 256Mi}
        {{- if .Values.gateway.gating }}
        - name: gating
          configMap:
            name: {{ $name }}-gating
        {{- end }}
        {{- if .Values.gateway.study }}
        - name: study
          configMap:
            name: {{ $name }}-study
        {{- end }}
      {{- with .Values.gateway.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.gateway.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.gateway.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 4 }}
  {{- with .Values.gateway.service.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
spec:
  type: {{ .Values.gateway.service.type }}
  selector:
    {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 4 }}
  ports:
    - {name: http, port: {{ .Values.gateway.service.port }}, targetPort: http, protocol: TCP}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  maxUnavailable: {{ .Values.gateway.pdb.maxUnavailable }}
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 6 }}
{{- if .Values.gateway.ingress.enabled }}
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    # WebSockets: long-lived connections, no buffering (ingress-nginx upgrades Connection headers itself)
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-buffering: "off"
    nginx.ingress.kubernetes.io/proxy-http-version: "1.1"
    {{- with .Values.gateway.ingress.annotations }}
    {{- toYaml . | nindent 4 }}
    {{- end }}
spec:
  {{- with .Values.gateway.ingress.className }}
  ingressClassName: {{ . }}
  {{- end }}
  {{- if .Values.gateway.ingress.tls.enabled }}
  tls:
    - hosts: [{{ .Values.gateway.ingress.host | quote }}]
      secretName: {{ .Values.gateway.ingress.tls.secretName | default (printf "%s-tls" $name) }}
  {{- end }}
  rules:
    - host: {{ .Values.gateway.ingress.host | quote }}
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: {{ $name }}
                port:
                  name: http
{{- end }}
