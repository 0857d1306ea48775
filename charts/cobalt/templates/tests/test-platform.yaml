# `helm test`: Redis answers (with the release's password, on a Redis Cluster too) and every pool has
# at least minWorkers workers registered (cobalt_operator/selfcheck.py; retried while workers start).
# `helm test <release> --logs` prints its report.
apiVersion: v1
kind: Pod
metadata:
  name: {{ include "cobalt.fullname" . }}-test-platform
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
    app.kubernetes.io/component: helm-test  # the Redis NetworkPolicy admits it
  annotations:
    helm.sh/hook: test
    helm.sh/hook-delete-policy: before-hook-creation  # kept until the next run: `helm test --logs` reads it
spec:
  restartPolicy: Never
  automountServiceAccountToken: false
  securityContext:
    {{- include "cobalt.podSecurityContext" . | nindent 4 }}
  containers:
    - name: selfcheck
      image: {{ include "cobalt.image" (dict "ctx" $ "image" .Values.operator.image) }}
      imagePullPolicy: {{ .Values.image.pullPolicy }}
      command: ["python", "-m", "cobalt_operator.selfcheck", "--timeout", "{{ .Values.helmTest.timeoutSeconds }}"]
      args:
        {{- range .Values.pools }}
        - --pool={{ .task }}:{{ .region }}:{{ if hasKey . "minWorkers" }}{{ .minWorkers }}{{ else }}1{{ end }}
        {{- end }}
      env:
        - name: COBALT_REDIS_URL
          value: {{ include "cobalt.redisUrl" . | quote }}
        {{- include "cobalt.redisPasswordEnv" . | nindent 8 }}
      resources:
        requests: {cpu: 10m, memory: 64Mi}
        limits: {cpu: 200m, memory: 128Mi}
      securityContext:
        {{- include "cobalt.containerSecurityContext" . | nindent 8 }}
