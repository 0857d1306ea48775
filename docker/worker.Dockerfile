# Cobalt worker: N simulation slots per process (MuJoCo), rendering (EGL on GPU nodes) and encoding.
# The operator runs it as: python -m worker --task T --region R --slots K (Redis from COBALT_REDIS_URL).
# Build from the repository root: docker build -f docker/worker.Dockerfile -t cobalt/worker .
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
# --build-arg EXTRAS=warp adds MuJoCo Warp (COBALT_ENGINE=warp) for GPU pools.
ARG EXTRAS=""
RUN pip wheel --no-cache-dir --wheel-dir /wheels ".${EXTRAS:+[$EXTRAS]}"

FROM python:3.11-slim
# EGL rendering on NVIDIA GPUs needs the `graphics` driver capability (the NVIDIA container runtime's
# default, `compute,utility`, mounts no EGL/GL libraries); `compute` is CUDA for MuJoCo Warp, `video`
# mounts NVENC's library (libnvidia-encode), `utility` nvidia-smi. A CPU node ignores them.
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MUJOCO_GL=egl \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility,video NVIDIA_VISIBLE_DEVICES=all
# GL/EGL runtime for headless rendering (libglvnd dispatches to the NVIDIA or the Mesa vendor library).
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1 libgles2 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
RUN groupadd --gid 10001 cobalt && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin cobalt
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels
USER 10001:10001
WORKDIR /home/cobalt
EXPOSE 9100
ENTRYPOINT ["python", "-m", "worker"]
