# The navtiles deployment (docs/scaling.md): nginx in front (port 8080) serving /tiles straight from the
# shared data volume with signed tile URLs (deploy/nginx.conf) and proxying the rest to the API; the API in
# NAVTILES_API_PROCESSES processes; job workers; a Dask scheduler and Dask workers running the PVS stage
# of the builds. One .env file (or the environment) gives:
#   NAVTILES_BOOTSTRAP_KEY     the first admin key
#   NAVTILES_TILE_URL_SECRET   signs tile URLs (API) and checks them (nginx): e.g. `openssl rand -hex 32`
#   NAVTILES_TILE_URL_BASE     where clients reach nginx's /tiles (default http://localhost:8080)
# The metadata database is sqlite in WAL mode on the data volume, so every service that opens it (api,
# worker) must run on the host that holds the volume; the Dask workers and nginx need only the files.
x-navtiles: &navtiles
  image: navtiles:latest
  volumes:
    - navtiles-data:/data
  restart: unless-stopped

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
  # Not used by navtiles yet: it reads no database setting and keeps its metadata in sqlite on the data
  # volume. PostgreSQL support is a later step; this service starts only with `--profile postgres`.
  postgres:
    image: postgres:16-bookworm
    profiles: ["postgres"]
    environment:
      POSTGRES_DB: navtiles
      POSTGRES_USER: navtiles
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-navtiles}
    volumes:
      - navtiles-pg:/var/lib/postgresql/data
volumes:
  navtiles-data:
  navtiles-pg:
