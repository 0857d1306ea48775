{{- $name := printf "%s-operator" (include "cobalt.fullname" .) }}
apiVersion: v1
kind: ServiceAccount
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 4 }}
automountServiceAccountToken: true
---
# Least privilege: exactly the verbs the operator uses (cobalt_operator/rbac.py; tests/chart checks it).
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
rules:
  - apiGroups: ["cobalt.dev"]
    resources: ["teleoppools"]
    verbs: ["list", "watch", "patch"]
  - apiGroups: ["cobalt.dev"]
    resources: ["teleoppools/status"]
    verbs: ["patch"]
  - apiGroups: ["apps"]
    resources: ["deployments"]
    verbs: ["get", "create", "patch", "delete"]
  - apiGroups: [""]
    resources: ["pods"]
    verbs: ["list", "patch", "delete"]
  - apiGroups: [""]
    resources: ["events"]
    verbs: ["create"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: {{ $name }}
subjects:
  - kind: ServiceAccount
    name: {{ $name }}
    namespace: {{ .Release.Namespace }}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 4 }}
spec:
  replicas: {{ .Values.operator.replicas }}
  # never two operators acting at once (kopf standalone mode)
  strategy:
    type: Recreate
  selector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "cobalt.labels" . | nindent 8 }}
        {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 8 }}
    spec:
      serviceAccountName: {{ $name }}
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- include "cobalt.podSecurityContext" . | nindent 8 }}
      containers:
        - name: operator
          image: {{ include "cobalt.image" (dict "ctx" $ "image" .Values.operator.image) }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          args:
            - run
            - --standalone
            - --namespace={{ .Release.Namespace }}
            - --liveness=http://0.0.0.0:8081/healthz
            - {{ if eq .Values.operator.logLevel "debug" }}--debug{{ else if eq .Values.operator.logLevel "warning" }}--quiet{{ else }}--verbose{{ end }}
            - -m
            - cobalt_operator.handlers
          env:
            - name: COBALT_REDIS_URL
              value: {{ include "cobalt.redisUrl" . | quote }}
            - name: COBALT_WORKER_REDIS_URL
              value: {{ include "cobalt.redisUrl" . | quote }}
            {{- include "cobalt.redisPasswordEnv" . | nindent 12 }}
            - name: COBALT_WORKER_REDIS_SECRET  # workers read the password from it, not from the operator
              value: {{ include "cobalt.redisSecret" . | quote }}
            - name: COBALT_OPERATOR_INTERVAL
              value: {{ .Values.operator.interval | quote }}
            - name: COBALT_RELEASE  # only this release's pools: two releases in one namespace never share pools
              value: {{ .Release.Name | quote }}
            - name: COBALT_OPERATOR_METRICS_PORT
              value: "8080"
          ports:
            - {name: metrics, containerPort: 8080, protocol: TCP}
            - {name: health, containerPort: 8081, protocol: TCP}
          livenessProbe:
            httpGet: {path: /healthz, port: health}
            initialDelaySeconds: 15
            periodSeconds: 20
          resources:
            {{- toYaml .Values.operator.resources | nindent 12 }}
          securityContext:
            {{- include "cobalt.containerSecurityContext" . | nindent 12 }}
      {{- with .Values.operator.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with .Values.operator.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $name }}-metrics
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 4 }}
spec:
  selector:
    {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 4 }}
  ports:
    - {name: metrics, port: 8080, targetPort: metrics, protocol: TCP}
