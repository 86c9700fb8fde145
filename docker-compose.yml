# The navtiles deployment (docs/scaling.md): nginx in front (port 8080) serving /tiles straight from the
# shared data volume with signed tile URLs (deploy/nginx.conf) and proxying the rest to the API; the API in
# NAVTILES_API_PROCESSES processes; job workers; a Dask scheduler and Dask workers running the navigation stages
# of the builds. One .env file (or the environment) gives:
#   NAVTILES_BOOTSTRAP_KEY     the first admin key
#   NAVTILES_TILE_URL_SECRET   signs tile URLs (API) and checks them (nginx): e.g. `openssl rand -hex 32`
#   NAVTILES_TILE_URL_BASE     where clients reach nginx's /tiles (default http://localhost:8080)
#   POSTGRES_PASSWORD          the metadata database's password (default navtiles)
# The metadata database is PostgreSQL (the postgres service, NAVTILES_DATABASE_URL); the api, worker, Dask
# and nginx services share the files on the data volume.
x-navtiles: &navtiles
  image: navtiles:latest
  volumes:
    - navtiles-data:/data
  restart: unless-stopped
x-database: &database postgresql://navtiles:${POSTGRES_PASSWORD:-navtiles}@postgres:5432/navtiles

services:
  api:
    <<: *navtiles
    build: .
    command: ["navtiles", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data", "--workers", "0",
              "--processes", "${NAVTILES_API_PROCESSES:-2}"]
    environment:
      NAVTILES_BOOTSTRAP_KEY: ${NAVTILES_BOOTSTRAP_KEY:?set NAVTILES_BOOTSTRAP_KEY to an admin key}
      NAVTILES_TILE_URL_SECRET: ${NAVTILES_TILE_URL_SECRET:?set NAVTILES_TILE_URL_SECRET (openssl rand -hex 32)}
      NAVTILES_TILE_URL_BASE: ${NAVTILES_TILE_URL_BASE:-http://localhost:8080}
      NAVTILES_DATABASE_URL: *database
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
  worker:
    <<: *navtiles
    command: ["navtiles", "worker", "--data-dir", "/data", "--workers", "2"]
    environment:
      NAVTILES_DASK_SCHEDULER: tcp://dask-scheduler:8786
      NAVTILES_DATABASE_URL: *database
    depends_on:
      api:
        condition: service_healthy
      dask-scheduler:
        condition: service_started
  dask-scheduler:
    image: navtiles:latest
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    restart: unless-stopped
  dask-worker:
    image: navtiles:latest
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "2", "--nthreads", "1"]
    environment:
      # workers.executor.DASK_WORKER_ENV: fewer wake-ups of the worker's own threads, which take the
      # GIL from the task running (the profiler's stack samples, the event loop's tick, the monitors)
      DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED: "False"
      DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL: "500ms"
      DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL: "1s"
      DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL: "2s"
    depends_on:
      - dask-scheduler
    restart: unless-stopped
  tiles:
    image: nginx:1.27-alpine
    depends_on:
      api:
        condition: service_healthy
    environment:
      NAVTILES_TILE_URL_SECRET: ${NAVTILES_TILE_URL_SECRET:?set NAVTILES_TILE_URL_SECRET (openssl rand -hex 32)}
      # the image's envsubst writes only these into the template (nginx's own $variables stay)
      NGINX_ENVSUBST_FILTER: "^NAVTILES_"
    ports:
      - "8080:80"
    volumes:
      - navtiles-data:/data:ro
      - ./deploy/nginx.conf:/etc/nginx/templates/default.conf.template:ro
    restart: unless-stopped
  # the metadata database (maps, jobs, keys, sensors, events, ...): server/db.py migrates it at start
  postgres:
    image: postgres:16-bookworm
    environment:
      POSTGRES_DB: navtiles
      POSTGRES_USER: navtiles
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-navtiles}
    volumes:
      - navtiles-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "navtiles", "-d", "navtiles"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped
volumes:
  navtiles-data:
  navtiles-pg:
