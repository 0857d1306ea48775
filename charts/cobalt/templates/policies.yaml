{{- if .Values.networkPolicy.enabled }}
{{- $np := .Values.networkPolicy }}
{{- $release := .Release.Name }}
# Every pod of the release gets ingress and egress rules, so the chart works under a default-deny
# policy in both directions. Peers are chosen by component *and* release: any pod can claim
# component=worker, not this release's instance label (the operator puts it on its workers).
# Redis is the bus: only this release's gateway, operator, workers and `helm test` pods reach it;
# it reaches nothing.
{{- if .Values.redis.enabled }}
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
  policyTypes: [Ingress, Egress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/instance: {{ $release }}
            matchExpressions:
              - {key: app.kubernetes.io/component, operator: In, values: [gateway, operator, worker, helm-test]}
      ports:
        - {port: 6379, protocol: TCP}
    {{- $robotHosts := list }}
    {{- range .Values.robots }}{{ with .hostCIDR }}{{ $robotHosts = append $robotHosts . }}{{ end }}{{ end }}
    {{- if $robotHosts }}
    # Robot stations run on the host network: their traffic comes from their node's address.
    - from:
        {{- range $robotHosts }}
        - ipBlock: {cidr: {{ . | quote }}}
        {{- end }}
      ports:
        - {port: 6379, protocol: TCP}
    {{- end }}
  egress: []
---
{{- end }}
# Gateway: its HTTP/WebSocket port from anywhere; WebRTC media (UDP, any port: ICE picks them) with
# the CIDRs of networkPolicy.media and with the in-chart TURN server. Out: DNS, Redis, media, TURN.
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
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - {port: {{ .Values.gateway.port }}, protocol: TCP}
    {{- with $np.media.cidrs }}
    - from:
        {{- range . }}
        - ipBlock: {cidr: {{ . | quote }}}
        {{- end }}
      ports:
        - {protocol: UDP}
    {{- end }}
    {{- if .Values.turn.enabled }}
    - from:
        - podSelector:
            matchLabels:
              {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 14 }}
      ports:
        - {protocol: UDP}
    {{- end }}
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    {{- include "cobalt.redisEgress" . | nindent 4 }}
    {{- with $np.media.cidrs }}
    - to:
        {{- range . }}
        - ipBlock: {cidr: {{ . | quote }}}
        {{- end }}
      ports:
        - {protocol: UDP}
    {{- end }}
    {{- if .Values.turn.enabled }}
    - to:
        - podSelector:
            matchLabels:
              {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 14 }}
      ports:  # the listening port (allocations) and the relay ports (media to a browser's relay address)
        - {protocol: UDP}
        - {port: {{ .Values.turn.port }}, protocol: TCP}
    {{- end }}
---
# Operator: metrics and kopf's health port in; DNS, Redis and the Kubernetes API server out.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-operator
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "operator") | nindent 6 }}
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - {port: 8080, protocol: TCP}
        - {port: 8081, protocol: TCP}
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    {{- include "cobalt.redisEgress" . | nindent 4 }}
    - {{- include "cobalt.cidrPeers" $np.apiServer.cidrs | nindent 6 }}
      ports:
        {{- range $np.apiServer.ports }}
        - {port: {{ . }}, protocol: TCP}
        {{- end }}
---
# Workers (this release's, built by the operator): metrics and probes in (9100); DNS, Redis and
# object storage out. Nothing else: a worker never talks to the gateway or the API server.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-workers
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/component: worker
      app.kubernetes.io/managed-by: cobalt-operator
      app.kubernetes.io/instance: {{ $release }}
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - {port: 9100, protocol: TCP}
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    {{- include "cobalt.redisEgress" . | nindent 4 }}
    {{- if .Values.storage.url }}
    - {{- include "cobalt.cidrPeers" $np.storage.cidrs | nindent 6 }}
      ports:
        {{- range $np.storage.ports }}
        - {port: {{ . }}, protocol: TCP}
        {{- end }}
    {{- end }}
---
# The uninstall hook Job (it deletes the pools through the API): DNS and the API server out, nothing in.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-uninstall
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "uninstall") | nindent 6 }}
  policyTypes: [Ingress, Egress]
  ingress: []
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    - {{- include "cobalt.cidrPeers" $np.apiServer.cidrs | nindent 6 }}
      ports:
        {{- range $np.apiServer.ports }}
        - {port: {{ . }}, protocol: TCP}
        {{- end }}
---
# `helm test` pods: DNS, Redis and the gateway's port out, nothing in.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-helm-test
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/instance: {{ $release }}
      app.kubernetes.io/component: helm-test
  policyTypes: [Ingress, Egress]
  ingress: []
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    {{- include "cobalt.redisEgress" . | nindent 4 }}
    - to:
        - podSelector:
            matchLabels:
              {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 14 }}
      ports:
        - {port: {{ .Values.gateway.port }}, protocol: TCP}
{{- if .Values.turn.enabled }}
---
# TURN (coturn): allocations from anywhere (browsers outside the cluster), relay ports from anywhere
# (browsers' peers) and from gateways; it relays only to this release's gateways (no open relay into
# the cluster) and resolves names.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ include "cobalt.fullname" . }}-turn
  labels:
    {{- include "cobalt.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "cobalt.selector" (dict "ctx" $ "component" "turn") | nindent 6 }}
  policyTypes: [Ingress, Egress]
  ingress:
    - ports:
        - {port: {{ .Values.turn.port }}, protocol: UDP}
        - {port: {{ .Values.turn.port }}, protocol: TCP}
        - {port: {{ .Values.turn.relayPortMin }}, endPort: {{ .Values.turn.relayPortMax }}, protocol: UDP}
  egress:
    {{- include "cobalt.dnsEgress" . | nindent 4 }}
    - to:
        - podSelector:
            matchLabels:
              {{- include "cobalt.selector" (dict "ctx" $ "component" "gateway") | nindent 14 }}
      ports:
        - {protocol: UDP}
{{- end }}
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
