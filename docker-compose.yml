# One API process and one worker process sharing a data volume (sqlite in WAL mode + map files), and
# nginx in front (port 8080) serving the cell and delta tiles straight from the volume (deploy/nginx.conf).
# Set NAVTILES_BOOTSTRAP_KEY in the environment or an .env file: it is the first admin key.
services:
  api:
    build: .
    image: navtiles:latest
    command: ["navtiles", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data", "--workers", "0"]
    environment:
      NAVTILES_BOOTSTRAP_KEY: ${NAVTILES_BOOTSTRAP_KEY:?set NAVTILES_BOOTSTRAP_KEY to an admin key}
    ports:
      - "8000:8000"
    volumes:
      - navtiles-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
  worker:
    image: navtiles:latest
    command: ["navtiles", "worker", "--data-dir", "/data", "--workers", "2"]
    depends_on:
      api:
        condition: service_healthy
    volumes:
      - navtiles-data:/data
  tiles:
    image: nginx:1.27-alpine
    depends_on:
      api:
        condition: service_healthy
    ports:
      - "8080:80"
    volumes:
      - navtiles-data:/data:ro
      - ./deploy/nginx.conf:/etc/nginx/conf.d/default.conf:ro
volumes:
  navtiles-data:
