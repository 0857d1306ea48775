# Cobalt gateway: sessions, allocator, WebSocket + media on :8765 (/healthz, /metrics, /ws).
# Build from the repository root: docker build -f docker/gateway.Dockerfile -t cobalt/gateway .
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md* ./
COPY protocol protocol
COPY dataset dataset
COPY worker worker
COPY gateway gateway
COPY loadtest loadtest
COPY cobalt cobalt
COPY operator operator
RUN pip wheel --no-cache-dir --wheel-dir /wheels .

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
RUN groupadd --gid 10001 cobalt && useradd --uid 10001 --gid 10001 --no-create-home --shell /usr/sbin/nologin cobalt
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels
USER 10001:10001
EXPOSE 8765
ENTRYPOINT ["python", "-m", "gateway"]
