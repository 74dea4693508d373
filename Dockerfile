# Surfplan REST service.
#   docker build -t surfplan .
#   docker run -p 8000:8000 -v surfplan-data:/data surfplan
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/var/cache/surfplan/numba

RUN groupadd --system --gid 10001 surfplan \
    && useradd --system --uid 10001 --gid surfplan --no-create-home \
       --home-dir /nonexistent --shell /usr/sbin/nologin surfplan

# Install the package the same way as the README (pip install of this directory).
WORKDIR /src
COPY pyproject.toml README.md ./
COPY planner ./planner
COPY schemas ./schemas
COPY service ./service
RUN pip install . \
    && rm -rf /src

# Compile the planner's numba kernels at build time (from the installed package), so a
# container's first request does not pay the JIT.
WORKDIR /
RUN python -m planner.warmup \
    && mkdir -p /data "$NUMBA_CACHE_DIR" \
    && chown -R 10001:10001 /data "$NUMBA_CACHE_DIR"

# SIGTERM (docker stop) lets running requests and jobs finish within
# SURFPLAN_SHUTDOWN_GRACE_S (30 s) and hands the rest back; give the container
# longer than that before it is killed: docker stop -t 40, or stop_grace_period
ENV SURFPLAN_SHUTDOWN_GRACE_S=30
STOPSIGNAL SIGTERM

USER 10001:10001
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

CMD ["surfplan", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]
