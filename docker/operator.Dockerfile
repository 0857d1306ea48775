# Cobalt operator (kopf): scales each TeleopPool's worker Deployment with demand read from Redis.
# Build from the repository root: docker build -f docker/operator.Dockerfile -t cobalt/operator .
# The chart runs: kopf run --standalone --namespace=<ns> --liveness=http://0.0.0.0:8081/healthz -m cobalt_operator.handlers
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PYTHONPATH=/app:/app/operator
WORKDIR /app
# Only what the operator imports: protocol (layer 0) and cobalt_operator; no MuJoCo in this image.
RUN pip install --no-cache-dir "kopf==1.45.2" "kubernetes_asyncio>=31" "redis[hiredis]>=5" \
      "prometheus-client>=0.20" "msgspec>=0.18" "pyjwt>=2.8"
COPY protocol protocol
COPY operator/cobalt_operator operator/cobalt_operator
RUN groupadd --gid 10001 cobalt && useradd --uid 10001 --gid 10001 --no-create-home --shell /usr/sbin/nologin cobalt
USER 10001:10001
EXPOSE 8080 8081
ENTRYPOINT ["kopf"]
# the chart passes the namespace and health flags; this default watches every namespace (needs a ClusterRole)
CMD ["run", "--standalone", "--all-namespaces", "-m", "cobalt_operator.handlers"]
