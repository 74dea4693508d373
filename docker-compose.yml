# Surfplan scaled out: two service replicas on one shared map store, and a Dask
# cluster (a scheduler and two workers) that computes their large distance matrices.
#   docker compose up --build
# Replicas answer on http://localhost:8001 and http://localhost:8002; put your load
# balancer in front of both. Every container runs the image of ./Dockerfile.

x-surfplan: &surfplan
  image: surfplan:latest
  build: .
  restart: unless-stopped

services:
  scheduler:
    <<: *surfplan
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786",
              "--dashboard-address", ":8787"]
    ports:
      - "8787:8787"  # the Dask dashboard
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8787/health', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 10

  worker:
    <<: *surfplan
    # the preload loads the path kernels before the first task; a task names the
    # store's path as the replicas see it, so the volume is mounted at the same path
    # (read-only: workers never write)
    command: ["dask", "worker", "tcp://scheduler:8786", "--preload", "service.cluster.worker",
              "--nworkers", "1", "--dashboard-address", ":8788"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8788/health', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 30s
    deploy:
      replicas: 2
    volumes:
      - surfplan-data:/data:ro
    depends_on:
      scheduler:
        condition: service_healthy

  surfplan-1:
    <<: *surfplan
    # SIGTERM: running requests and jobs get SURFPLAN_SHUTDOWN_GRACE_S (30 s) to
    # finish, the rest is handed back to the other replica; then the process exits
    stop_signal: SIGTERM
    stop_grace_period: 40s
    environment: &replica-env
      SURFPLAN_DATA_DIR: /data
      SURFPLAN_DASK_SCHEDULER: tcp://scheduler:8786
      SURFPLAN_DASK_MIN_CELLS: "2500"
      SURFPLAN_DASK_CONNECT_TIMEOUT_S: "30"
      # the jobs of both replicas in the shared volume's SQLite file (jobs.sqlite3);
      # replicas on several hosts: SURFPLAN_DATABASE_URL=postgresql://...
      SURFPLAN_SHUTDOWN_GRACE_S: "30"
    volumes:
      - surfplan-data:/data
    ports:
      - "8001:8000"
    depends_on:
      scheduler:
        condition: service_healthy

  surfplan-2:
    <<: *surfplan
    stop_signal: SIGTERM
    stop_grace_period: 40s
    environment: *replica-env
    volumes:
      - surfplan-data:/data
    ports:
      - "8002:8000"
    depends_on:
      scheduler:
        condition: service_healthy

volumes:
  # one volume shared by every replica and worker; across hosts use a ReadWriteMany
  # (NFS-like) volume that supports flock
  surfplan-data:
