# promtool unit tests of charts/cobalt/files/alerts.yaml: every alert once firing (pool lift/local or
# gateway gw-a) and once not (pool lift/eu or gw-b, a near miss), from synthetic series sampled each minute.
# Run: promtool test rules tests/prometheus/alerts_test.yaml (tests/prometheus/test_rules.py does).
rule_files:
  - ../../charts/cobalt/files/alerts.yaml
evaluation_interval: 1m
tests:
  - name: tick overruns above 5 % for 5 min
    interval: 1m
    input_series:
      # 20 Hz: 1200 ticks a minute; local misses 10 % of them, eu 4 % (below the threshold).
      - series: cobalt_worker_tick_seconds_count{task="lift", region="local", instance="w1"}
        values: 0+1200x30
      - series: cobalt_worker_tick_overruns_total{task="lift", region="local", instance="w1"}
        values: 0+120x30
      - series: cobalt_worker_tick_seconds_count{task="lift", region="eu", instance="w2"}
        values: 0+1200x30
      - series: cobalt_worker_tick_overruns_total{task="lift", region="eu", instance="w2"}
        values: 0+48x30
    alert_rule_test:
      - {eval_time: 4m, alertname: CobaltWorkerTickOverruns, exp_alerts: []}
      - eval_time: 12m
        alertname: CobaltWorkerTickOverruns
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: 10% of worker ticks miss their deadline"
              description: "Workers cannot keep the control rate: operators feel lag and demos get irregular time steps. Give workers more CPU, fewer slots per worker, or a longer physics timestep."

  - name: queue wait p90 above 30 s for 5 min
    interval: 1m
    input_series:
      # local: every join waits 30-60 s; eu: every join is served within 1 s.
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="local", le="1"}', values: 0x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="local", le="30"}', values: 0x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="local", le="60"}', values: 0+10x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="local", le="+Inf"}', values: 0+10x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="eu", le="1"}', values: 0+10x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="eu", le="30"}', values: 0+10x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="eu", le="60"}', values: 0+10x30}
      - {series: 'cobalt_gateway_assignment_seconds_bucket{task="lift", region="eu", le="+Inf"}', values: 0+10x30}
    alert_rule_test:
      - {eval_time: 3m, alertname: CobaltQueueWaitHigh, exp_alerts: []}
      - eval_time: 12m
        alertname: CobaltQueueWaitHigh
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: 90 % of joins waited up to 57s for a slot"
              description: "Operators wait too long for a slot. Check that the pool can scale (maxWorkers, node capacity)."

  - name: no free slot while at maxWorkers
    interval: 1m
    input_series:
      # local: full at its maximum of 4; eu: also full, but at 2 of 4 workers (the operator scales it up).
      - {series: 'cobalt_operator_free_slots{task="lift", region="local"}', values: 0x30}
      - {series: 'cobalt_operator_workers{task="lift", region="local"}', values: 4x30}
      - {series: 'cobalt_operator_max_workers{task="lift", region="local"}', values: 4x30}
      - {series: 'cobalt_operator_free_slots{task="lift", region="eu"}', values: 0x30}
      - {series: 'cobalt_operator_workers{task="lift", region="eu"}', values: 2x30}
      - {series: 'cobalt_operator_max_workers{task="lift", region="eu"}', values: 4x30}
      # de: at its maximum but with free slots.
      - {series: 'cobalt_operator_free_slots{task="lift", region="de"}', values: 3x30}
      - {series: 'cobalt_operator_workers{task="lift", region="de"}', values: 4x30}
      - {series: 'cobalt_operator_max_workers{task="lift", region="de"}', values: 4x30}
    alert_rule_test:
      - {eval_time: 2m, alertname: CobaltPoolFullAtMaxWorkers, exp_alerts: []}
      - eval_time: 10m
        alertname: CobaltPoolFullAtMaxWorkers
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: no free slot and the pool is at maxWorkers"
              description: "New operators queue until someone leaves. Raise the TeleopPool's maxWorkers if the cluster has room."

  - name: command round trip p99 above 250 ms for 5 min
    interval: 1m
    input_series:
      # local: command round trips of 300-500 ms; eu: fast commands (< 50 ms) but slow video frames,
      # which this alert must ignore (kind="frame").
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="local", kind="command_rtt", le="0.05"}', values: 0x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="local", kind="command_rtt", le="0.3"}', values: 0x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="local", kind="command_rtt", le="0.5"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="local", kind="command_rtt", le="+Inf"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="command_rtt", le="0.05"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="command_rtt", le="0.3"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="command_rtt", le="0.5"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="command_rtt", le="+Inf"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="frame", le="0.05"}', values: 0x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="frame", le="0.3"}', values: 0x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="frame", le="0.5"}', values: 0+10x30}
      - {series: 'cobalt_gateway_latency_seconds_bucket{task="lift", region="eu", kind="frame", le="+Inf"}', values: 0+10x30}
    alert_rule_test:
      - {eval_time: 3m, alertname: CobaltCommandLatencyHigh, exp_alerts: []}
      - eval_time: 12m
        alertname: CobaltCommandLatencyHigh
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: command round trip p99 498ms"
              description: "Clients report a p99 command-to-state round trip above 250 ms. Look at worker tick overruns, Redis latency and the network between clients and the gateway's region."

  - name: sessions re-homed off a lost worker
    interval: 1m
    input_series:
      # local: two sessions re-homed at minute 3; eu: none.
      - {series: 'cobalt_gateway_rehomed_sessions_total{task="lift", region="local", instance="gw-a"}', values: 0 0 0 2 2 2 2 2 2 2 2 2 2 2 2}
      - {series: 'cobalt_gateway_rehomed_sessions_total{task="lift", region="eu", instance="gw-a"}', values: 0x14}
    alert_rule_test:
      - {eval_time: 2m, alertname: CobaltSessionsRehomed, exp_alerts: []}
      - eval_time: 4m
        alertname: CobaltSessionsRehomed
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: 2 session(s) lost their worker in 5 min"
              description: "A worker stopped heartbeating (crash, OOM kill, node loss) and its sessions were re-homed. Check worker pod restarts and logs."
      - {eval_time: 14m, alertname: CobaltSessionsRehomed, exp_alerts: []}

  - name: Redis unreachable for 1 min
    interval: 1m
    input_series:
      - {series: 'cobalt_gateway_redis_up{instance="gw-a"}', values: 1 1 0 0 0 0 0}
      - {series: 'cobalt_gateway_redis_up{instance="gw-b"}', values: 1 1 1 0 1 1 1}
    alert_rule_test:
      - {eval_time: 2m, alertname: CobaltRedisUnreachable, exp_alerts: []}
      - eval_time: 5m
        alertname: CobaltRedisUnreachable
        exp_alerts:
          - exp_labels: {severity: critical, instance: gw-a}
            exp_annotations:
              summary: "gateway gw-a cannot reach Redis"
              description: "Without the bus no session is assigned and no command reaches a worker. Check the Redis pod and the network policy."

  - name: episodes driven but not recorded (the journal disk refused them)
    interval: 1m
    input_series:
      # local: two workers' disks filled at minute 3 (3 episodes refused); eu: none refused.
      - {series: 'cobalt_worker_recording_failures_total{task="lift", region="local", instance="w1"}', values: 0 0 0 2 2 2 2 2 2 2 2 2 2 2 2}
      - {series: 'cobalt_worker_recording_failures_total{task="lift", region="local", instance="w2"}', values: 0 0 0 1 1 1 1 1 1 1 1 1 1 1 1}
      - {series: 'cobalt_worker_recording_failures_total{task="lift", region="eu", instance="w3"}', values: 0x14}
    alert_rule_test:
      - {eval_time: 2m, alertname: CobaltEpisodesNotRecorded, exp_alerts: []}
      - eval_time: 4m
        alertname: CobaltEpisodesNotRecorded
        exp_alerts:
          - exp_labels: {severity: critical, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: 3 episode(s) driven but not recorded in 5 min"
              description: "A worker's journal disk refused its writes (full or failing): operators keep driving, and their episodes are not recorded from that step on. Free or grow the journal volume (the data dir's journal/), and check that demos reach storage (CobaltDemosWaitingForUpload)."
      - {eval_time: 14m, alertname: CobaltEpisodesNotRecorded, exp_alerts: []}

  - name: finished demos waiting to be written out for 15 min
    interval: 1m
    input_series:
      # local: 2 journals nobody holds (storage is failing); eu: one came and was written out in 5 min.
      - {series: 'cobalt_worker_journals_waiting{task="lift", region="local", instance="w1"}', values: 0 0 2x30}
      - {series: 'cobalt_worker_journals_waiting{task="lift", region="local", instance="w3"}', values: 0 0 2x30}
      - {series: 'cobalt_worker_journals_waiting{task="lift", region="eu", instance="w2"}', values: 0 1 1 1 1 1 0x30}
    alert_rule_test:
      - {eval_time: 10m, alertname: CobaltDemosWaitingForUpload, exp_alerts: []}
      - eval_time: 20m
        alertname: CobaltDemosWaitingForUpload
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: 2 finished episode journal(s) not yet written out"
              description: "Episode journals that no live writer holds have stayed for 15 min: finished demos are not reaching durable storage (storage unreachable or full). They are safe in the journals; fix storage, and the workers' periodic sweep writes them out."

  - name: operator evaluations failing for 10 min
    interval: 1m
    input_series:
      # local: one failure a minute; eu: a single failure at minute 2, then none.
      - {series: 'cobalt_operator_reconcile_errors_total{task="lift", region="local"}', values: 0+1x30}
      - {series: 'cobalt_operator_reconcile_errors_total{task="lift", region="eu"}', values: 0 0 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1}
    alert_rule_test:
      - {eval_time: 5m, alertname: CobaltOperatorReconcileErrors, exp_alerts: []}
      - eval_time: 15m
        alertname: CobaltOperatorReconcileErrors
        exp_alerts:
          - exp_labels: {severity: warning, task: lift, region: local}
            exp_annotations:
              summary: "lift/local: the operator's pool evaluations keep failing"
              description: "The pool is not being scaled. Check the operator's logs (Redis or the Kubernetes API unreachable, RBAC)."
