{{- if .Values.networkPolicy.enabled }}
# Redis is the bus: only the platform's own pods may reach it.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-redis
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "redis") | nindent 6 }}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:  # this release's pods only (the operator labels its workers with the release)
            matchLabels:
              app.kubernetes.io/instance: {{ .Release.Name }}
            matchExpressions:
              - {key: app.kubernetes.io/component, operator: In, values: [gateway, operator, worker]}
      ports:
        - {port: 6379, protocol: TCP}
---
# Gateway: public HTTP/WebSocket port.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-gateway
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 6 }}
  policyTypes: [Ingress]
  ingress:
    - ports:
        - {port: {{ .Values.gateway.port }}, protocol: TCP}
---
# Operator and workers: metrics (and the operator's health port) only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-metrics-only
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchExpressions:
      - {key: app.kubernetes.io/component, operator: In, values: [operator, worker]}
  policyTypes: [Ingress]
  ingress:
    - ports:
        - {port: 8080, protocol: TCP}
        - {port: 8081, protocol: TCP}
        - {port: 9100, protocol: TCP}
{{- end }}
---
# Workers holding a live session: a node drain may evict none of them (the operator labels busy
# pods cobalt.dev/busy=true each interval, and removes the label once they are idle, so idle
# workers stay freely evictable: one PDB per pod, as the eviction API requires). Agones does the
# same for allocated game servers.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ include "cobalt.fullname" . }}-busy-workers
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: cobalt-worker
      app.kubernetes.io/managed-by: cobalt-operator
      cobalt.dev/busy: "true"
