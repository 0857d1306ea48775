{{- if and .Values.redis.auth.enabled (not .Values.redis.auth.existingSecret) }}
{{- $secret := printf "%s-redis" (include "cobalt.fullname" .) }}
{{- $old := lookup "v1" "Secret" .Release.Namespace $secret }}
apiVersion: v1
kind: Secret
metadata:
  name: {{ $secret }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/resource-policy: keep
type: Opaque
data:
  # kept across upgrades (every service and worker reads it at start)
  password: {{ if $old }}{{ index $old.data "password" }}{{ else }}{{ randAlphaNum 40 | b64enc }}{{ end }}
---
{{- end }}
{{- if .Values.redis.enabled }}
{{- $name := printf "%s-redis" (include "cobalt.fullname" .) }}
apiVersion: v1
kind: Service
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 4 }}
spec:
  selector:
    {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 4 }}
  ports:
    - {name: redis, port: 6379, targetPort: redis, protocol: TCP}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 4 }}
spec:
  serviceName: {{ $name }}
  replicas: 1
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "cobalt.labels" . | nindent 8 }}
        {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 8 }}
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: redis
          image: {{ printf "%s:%s" .Values.redis.image.repository .Values.redis.image.tag }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          {{- if .Values.redis.auth.enabled }}
          env:
            - name: REDISCLI_AUTH  # redis-cli (the readiness probe) authenticates with it
              valueFrom:
                secretKeyRef: {name: {{ include "cobalt.redisSecret" . }}, key: password}
          {{- end }}
          args:
            - --dir
            - /data
            {{- if .Values.redis.auth.enabled }}
            - --requirepass
            - $(REDISCLI_AUTH)
            {{- end }}
            {{- if .Values.redis.persistence.enabled }}
            - --appendonly
            - "yes"
            {{- else }}
            - --save
            - ""
            - --appendonly
            - "no"
            {{- end }}
          ports:
            - {name: redis, containerPort: 6379, protocol: TCP}
          readinessProbe:
            exec:
              command: ["redis-cli", "ping"]
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: redis}
            initialDelaySeconds: 10
            periodSeconds: 15
          resources:
            {{- toYaml .Values.redis.resources | nindent 12 }}
          securityContext:
            {{- include "cobalt.containerSecurityContext" . | nindent 12 }}
          volumeMounts:
            - {name: data, mountPath: /data}
      {{- if not .Values.redis.persistence.enabled }}
      volumes:
        - name: data
          emptyDir: {}
      {{- end }}
  {{- if .Values.redis.persistence.enabled }}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        {{- with .Values.redis.persistence.storageClass }}
        storageClassName: {{ . }}
        {{- end }}
        resources:
          requests:
            storage: {{ .Values.redis.persistence.size }}
  {{- end }}
{{- end }}
