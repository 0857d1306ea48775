{{- define "cobalt.name" -}}
{{- .Chart.Name | trunc 63 | trimSuffix "-" -}}
{{- end -}}

{{- define "cobalt.fullname" -}}
{{- if contains .Chart.Name .Release.Name -}}
{{- .Release.Name | trunc 63 | trimSuffix "-" -}}
{{- else -}}
{{- printf "%s-%s" .Release.Name .Chart.Name | trunc 63 | trimSuffix "-" -}}
{{- end -}}
{{- end -}}

{{- define "cobalt.labels" -}}
helm.sh/chart: {{ printf "%s-%s" .Chart.Name .Chart.Version | replace "+" "_" }}
app.kubernetes.io/part-of: cobalt
app.kubernetes.io/instance: {{ .Release.Name }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
{{- end -}}

{{/* selector labels of one component: (dict "ctx" $ "component" "gateway") */}}
{{- define "cobalt.selector" -}}
app.kubernetes.io/name: {{ printf "cobalt-%s" .component }}
app.kubernetes.io/instance: {{ .ctx.Release.Name }}
app.kubernetes.io/component: {{ .component }}
{{- end -}}

{{/* image reference: (dict "ctx" $ "image" .Values.gateway.image) */}}
{{- define "cobalt.image" -}}
{{- $tag := .image.tag | default .ctx.Values.image.tag | default .ctx.Chart.AppVersion -}}
{{- printf "%s/%s:%s" .ctx.Values.image.registry .image.repository $tag -}}
{{- end -}}

{{- define "cobalt.redisUrl" -}}
{{- if .Values.redis.enabled -}}
{{- printf "redis://%s-redis:6379/0" (include "cobalt.fullname" .) -}}
{{- else -}}
{{- $url := required "redis.external.url is required when redis.enabled is false" .Values.redis.external.url -}}
{{- if and .Values.redis.external.cluster (not (contains "+cluster://" $url)) -}}
{{- $url = regexReplaceAll "^(rediss?)://" $url "${1}+cluster://" -}}
{{- end -}}
{{- $url -}}
{{- end -}}
{{- end -}}

{{/* Secret (key `password`) with Redis' password; empty when auth is off. */}}
{{- define "cobalt.redisSecret" -}}
{{- if .Values.redis.auth.enabled -}}
{{- .Values.redis.auth.existingSecret | default (printf "%s-redis" (include "cobalt.fullname" .)) -}}
{{- end -}}
{{- end -}}

{{/* env entry giving a container Redis' password (protocol/bus.py reads it) */}}
{{- define "cobalt.redisPasswordEnv" -}}
{{- if .Values.redis.auth.enabled }}
- name: COBALT_REDIS_PASSWORD
  valueFrom:
    secretKeyRef: {name: {{ include "cobalt.redisSecret" . }}, key: password}
{{- end }}
{{- end -}}

{{- define "cobalt.gatewaySecret" -}}
{{- .Values.gateway.existingSecret | default (printf "%s-gateway" (include "cobalt.fullname" .)) -}}
{{- end -}}

{{- define "cobalt.podSecurityContext" -}}
runAsNonRoot: true
runAsUser: 10001
runAsGroup: 10001
fsGroup: 10001
seccompProfile:
  type: RuntimeDefault
{{- end -}}

{{- define "cobalt.containerSecurityContext" -}}
allowPrivilegeEscalation: false
readOnlyRootFilesystem: true
capabilities:
  drop: ["ALL"]
{{- end -}}

{{/* NetworkPolicy `to:` of a list of CIDRs (nothing when empty: the rule's ports to any address) */}}
{{- define "cobalt.cidrPeers" -}}
{{- if . }}
to:
  {{- range . }}
  - ipBlock: {cidr: {{ . | quote }}}
  {{- end }}
{{- end }}
{{- end -}}

{{/* egress rule: cluster DNS (networkPolicy.dns) */}}
{{- define "cobalt.dnsEgress" -}}
- to:
    - namespaceSelector:
        {{- toYaml .Values.networkPolicy.dns.namespaceSelector | nindent 8 }}
      podSelector:
        {{- toYaml .Values.networkPolicy.dns.podSelector | nindent 8 }}
  ports:
    - {port: 53, protocol: UDP}
    - {port: 53, protocol: TCP}
{{- end -}}

{{/* egress rule: Redis, the chart's pod or the external one (networkPolicy.externalRedis) */}}
{{- define "cobalt.redisEgress" -}}
{{- if .Values.redis.enabled }}
- to:
    - podSelector:
        matchLabels:
          {{- include "cobalt.selector" (dict "ctx" . "component" "redis") | nindent 10 }}
  ports:
    - {port: 6379, protocol: TCP}
{{- else }}
- {{- include "cobalt.cidrPeers" .Values.networkPolicy.externalRedis.cidrs | nindent 2 }}
  ports:
    {{- range .Values.networkPolicy.externalRedis.ports }}
    - {port: {{ . }}, protocol: TCP}
    {{- end }}
{{- end }}
{{- end -}}

{{- define "cobalt.turnSecret" -}}
{{- .Values.turn.existingSecret | default (printf "%s-turn" (include "cobalt.fullname" .)) -}}
{{- end -}}
