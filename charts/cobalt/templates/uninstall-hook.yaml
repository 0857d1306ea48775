{{- /*
pre-delete hook: helm deletes the operator's Role before the TeleopPools, and an operator without
rights can never release a pool's finalizer (pools stuck Terminating, GPU workers left running).
This Job deletes the release's pools first, while the operator still works, and waits for them to
go (cobalt_operator.uninstall; its Role is rbac.UNINSTALL_RULES, checked by tests/chart).
*/ -}}
{{- $name := printf "%s-uninstall" (include "cobalt.fullname" .) }}
apiVersion: v1
kind: ServiceAccount
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/hook: pre-delete
    helm.sh/hook-weight: "-10"
    helm.sh/hook-delete-policy: before-hook-creation,hook-succeeded
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/hook: pre-delete
    helm.sh/hook-weight: "-10"
    helm.sh/hook-delete-policy: before-hook-creation,hook-succeeded
rules:
  - apiGroups: ["cobalt.dev"]
    resources: ["teleoppools"]
    verbs: ["list", "delete"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/hook: pre-delete
    helm.sh/hook-weight: "-10"
    helm.sh/hook-delete-policy: before-hook-creation,hook-succeeded
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: {{ $name }}
subjects:
  - kind: ServiceAccount
    name: {{ $name }}
    namespace: {{ .Release.Namespace }}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: {{ $name }}
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
  annotations:
    helm.sh/hook: pre-delete
    helm.sh/hook-weight: "0"
    helm.sh/hook-delete-policy: before-hook-creation,hook-succeeded
spec:
  backoffLimit: 2
  activeDeadlineSeconds: 600
  template:
    metadata:
      labels:
        {{- include "cobalt.labels" . | nindent 8 }}
        {{- include "cobalt.selector" (dict "ctx" $ "component" "uninstall") | nindent 8 }}
    spec:
      restartPolicy: Never
      serviceAccountName: {{ $name }}
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- include "cobalt.podSecurityContext" . | nindent 8 }}
      containers:
        - name: uninstall
          image: {{ include "cobalt.image" (dict "ctx" $ "image" .Values.operator.image) }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          command: ["python", "-m", "cobalt_operator.uninstall", "--namespace", {{ .Release.Namespace | quote }},
                    "--release", {{ .Release.Name | quote }}, "--timeout", "540"]
          resources:
            requests: {cpu: 10m, memory: 64Mi}
            limits: {cpu: 200m, memory: 128Mi}
          securityContext:
            {{- include "cobalt.containerSecurityContext" . | nindent 12 }}
