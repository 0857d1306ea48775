# Cobalt's alerting rules (Prometheus rule-file format). The chart wraps them in a PrometheusRule when the
# cluster serves monitoring.coreos.com/v1; docs/prometheus-rules.yaml is the same file for a plain
# Prometheus (`rule_files:`). Each alert is unit-tested by tests/prometheus/alerts_test.yaml (promtool).
groups:
  - name: cobalt
    rules:
      - alert: CobaltWorkerTickOverruns
        expr: |
          sum by (task, region) (rate(cobalt_worker_tick_overruns_total[5m]))
            / sum by (task, region) (rate(cobalt_worker_tick_seconds_count[5m])) > 0.05
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: {{ $value | humanizePercentage }} of worker ticks miss their deadline"
          description: >-
            Workers cannot keep the control rate: operators feel lag and demos get irregular time steps.
            Give workers more CPU, fewer slots per worker, or a longer physics timestep.
      - alert: CobaltQueueWaitHigh
        expr: |
          histogram_quantile(0.9, sum by (le, task, region) (rate(cobalt_gateway_assignment_seconds_bucket[5m]))) > 30
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: 90 % of joins waited up to {{ $value | humanizeDuration }} for a slot"
          description: Operators wait too long for a slot. Check that the pool can scale (maxWorkers, node capacity).
      - alert: CobaltPoolFullAtMaxWorkers
        expr: |
          max by (task, region) (cobalt_operator_free_slots) == 0
            and on (task, region)
          max by (task, region) (cobalt_operator_workers - cobalt_operator_max_workers) >= 0
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: no free slot and the pool is at maxWorkers"
          description: New operators queue until someone leaves. Raise the TeleopPool's maxWorkers if the cluster has room.
      - alert: CobaltCommandLatencyHigh
        expr: |
          histogram_quantile(0.99, sum by (le, task, region) (rate(cobalt_gateway_latency_seconds_bucket{kind="command_rtt"}[5m]))) > 0.25
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: command round trip p99 {{ $value | humanizeDuration }}"
          description: >-
            Clients report a p99 command-to-state round trip above 250 ms. Look at worker tick overruns,
            Redis latency and the network between clients and the gateway's region.
      - alert: CobaltSessionsRehomed
        expr: sum by (task, region) (increase(cobalt_gateway_rehomed_sessions_total[5m])) > 0
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: {{ $value | humanize }} session(s) lost their worker in 5 min"
          description: A worker stopped heartbeating (crash, OOM kill, node loss) and its sessions were re-homed. Check worker pod restarts and logs.
      - alert: CobaltRedisUnreachable
        expr: max by (instance) (cobalt_gateway_redis_up) == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "gateway {{ $labels.instance }} cannot reach Redis"
          description: Without the bus no session is assigned and no command reaches a worker. Check the Redis pod and the network policy.
      - alert: CobaltDemosWaitingForUpload
        expr: max by (task, region) (cobalt_worker_journals_waiting) > 0
        for: 15m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: {{ $value | humanize }} finished episode journal(s) not yet written out"
          description: >-
            Episode journals that no live writer holds have stayed for 15 min: finished demos are not
            reaching durable storage (storage unreachable or full). They are safe in the journals; fix
            storage, and the workers' periodic sweep writes them out.
      - alert: CobaltEpisodesNotRecorded
        expr: sum by (task, region) (increase(cobalt_worker_recording_failures_total[5m])) > 0
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: {{ $value | humanize }} episode(s) driven but not recorded in 5 min"
          description: >-
            A worker's journal disk refused its writes (full or failing): operators keep driving, and
            their episodes are not recorded from that step on. Free or grow the journal volume (the data
            dir's journal/), and check that demos reach storage (CobaltDemosWaitingForUpload).
      - alert: CobaltOperatorReconcileErrors
        expr: sum by (task, region) (increase(cobalt_operator_reconcile_errors_total[5m])) > 0
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.task }}/{{ $labels.region }}: the operator's pool evaluations keep failing"
          description: The pool is not being scaled. Check the operator's logs (Redis or the Kubernetes API unreachable, RBAC).
