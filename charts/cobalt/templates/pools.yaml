{{- range $i, $p := .Values.pools }}
{{- if $i }}
---
{{- end }}
apiVersion: cobalt.dev/v1alpha1
kind: TeleopPool
metadata:
  name: {{ $p.name }}
  labels:
    {{- include "cobalt.labels" $ | nindent 4 }}
spec:
  task: {{ $p.task | quote }}
  region: {{ $p.region | quote }}
  slotsPerWorker: {{ $p.slotsPerWorker | default 4 }}
  minWorkers: {{ if hasKey $p "minWorkers" }}{{ $p.minWorkers }}{{ else }}1{{ end }}
  maxWorkers: {{ $p.maxWorkers | default 10 }}
  bufferSlots: {{ $p.bufferSlots | default 0 }}
  scaleDownDelaySeconds: {{ if hasKey $p "scaleDownDelaySeconds" }}{{ $p.scaleDownDelaySeconds }}{{ else }}120{{ end }}
  template:
    image: {{ $p.image | default (include "cobalt.image" (dict "ctx" $ "image" $.Values.worker.image)) | quote }}
    imagePullPolicy: {{ $.Values.image.pullPolicy }}
    {{- with $p.resources }}
    resources:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    {{- with $p.nodeSelector }}
    nodeSelector:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    {{- with $p.tolerations }}
    tolerations:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    terminationGracePeriodSeconds: {{ if hasKey $p "terminationGracePeriodSeconds" }}{{ $p.terminationGracePeriodSeconds }}{{ else }}300{{ end }}
    {{- with $p.priorityClassName }}
    priorityClassName: {{ . | quote }}
    {{- end }}
    {{- with $p.runtimeClassName }}
    runtimeClassName: {{ . | quote }}
    {{- end }}
    {{- with $p.affinity }}
    affinity:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    {{- with $p.topologySpreadConstraints }}
    topologySpreadConstraints:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    {{- with $p.env }}
    env:
      {{- toYaml . | nindent 6 }}
    {{- end }}
    {{- with $.Values.storage }}
    {{- if or .url .pvc }}
    storage:
      {{- with .url }}
      url: {{ . | quote }}
      {{- end }}
      {{- with .credentialsSecret }}
      credentialsSecret: {{ . | quote }}
      {{- end }}
      {{- with .pvc }}
      pvc: {{ . | quote }}
      {{- end }}
    {{- end }}
    {{- with .serviceAccountName }}
    serviceAccountName: {{ . | quote }}
    {{- end }}
    {{- end }}
{{- end }}
