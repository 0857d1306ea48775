apiVersion: v1
kind: Pod
metadata:
  name: {{ include "cobalt.fullname" . }}-test-gateway
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    app.kubernetes.io/component: helm-test
  annotations:
    helm.sh/hook: test
    helm.sh/hook-delete-policy: before-hook-creation  # kept until the next run: `helm test --logs` reads it
spec:
  restartPolicy: Never
  automountServiceAccountToken: false
  securityContext:
    runAsNonRoot: true
    runAsUser: 10001
    runAsGroup: 10001
    seccompProfile:
      type: RuntimeDefault
  containers:
    - name: healthz
      image: {{ .Values.helmTest.image }}
      command: ["curl", "--fail", "--silent", "--show-error", "--retry", "10", "--retry-connrefused", "--retry-delay", "3"]
      args: ["http://{{ include "cobalt.fullname" . }}-gateway:{{ .Values.gateway.service.port }}/healthz"]
      resources:
        requests: {cpu: 10m, memory: 16Mi}
        limits: {cpu: 100m, memory: 64Mi}
      securityContext:
        {{- include "cobalt.containerSecurityContext" . | nindent 8 }}
