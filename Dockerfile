# The navtiles server image: the API with the built viewer, and the same image runs workers.
FROM node:20-bookworm-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web/ ./
COPY schemas/ /src/schemas/
RUN npm run build

FROM python:3.11-slim-bookworm
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY server/ server/
COPY workers/ workers/
COPY tiles/ tiles/
COPY schemas/ schemas/
RUN pip install --no-cache-dir -e '.[dask,postgres]'
COPY --from=web /src/web/dist web/dist
ENV NAVTILES_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
CMD ["navtiles", "serve", "--host", "0.0.0.0", "--port", "8000"]
