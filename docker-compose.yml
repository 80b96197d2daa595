# PriorDrive with PostGIS. `docker compose up` starts the database and the service on :8000.
# Keys: docker compose exec priordrive priordrive keys create --role vehicle --vehicle-id veh42
# Prometheus on :9090 scrapes the service's metrics port 9464 (deploy/prometheus.yml). Checked with
# `docker compose config`; not run in CI.
services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: priordrive
      POSTGRES_PASSWORD: priordrive
      POSTGRES_DB: priordrive
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U priordrive -d priordrive"]
      interval: 2s
      timeout: 3s
      retries: 30
  priordrive:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      PRIORDRIVE_DB: postgresql+psycopg://priordrive:priordrive@db:5432/priordrive
      PRIORDRIVE_WORKERS: "2"
      PRIORDRIVE_METRICS_PORT: "9464"
      PRIORDRIVE_METRICS_DIR: /tmp/priordrive-metrics
      PRIORDRIVE_LOG_FORMAT: json
    ports:
      - "8000:8000"
    expose:
      - "9464"
  prometheus:
    image: prom/prometheus:v2.53.0
    depends_on:
      - priordrive
    volumes:
      - ./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
volumes:
  pgdata:
