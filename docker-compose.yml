# PriorDrive with PostGIS. `docker compose up` starts the database and the service on :8000.
# Keys: docker compose exec priordrive priordrive keys create --role vehicle --vehicle-id veh42
# Prometheus on :9090 scrapes the service's metrics port 9464 (deploy/prometheus.yml). `db-standby` is a hot
# standby streaming from `db` (pg_basebackup -R on first start; the replication role comes from
# deploy/db-primary-init.sh); the service reads GET endpoints from it (PRIORDRIVE_DB_READ, docs/scaling.md).
# Checked with `docker compose config` where docker has compose; not run in CI (tests/test_read_replicas.py
# runs the same streaming replication on a throwaway local pair instead).
services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: priordrive
      POSTGRES_PASSWORD: priordrive
      POSTGRES_DB: priordrive
      REPLICATION_PASSWORD: replicator
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./deploy/db-primary-init.sh:/docker-entrypoint-initdb.d/20-replication.sh:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U priordrive -d priordrive"]
      interval: 2s
      timeout: 3s
      retries: 30
  db-standby:
    image: postgis/postgis:15-3.4
    depends_on:
      db:
        condition: service_healthy
    user: postgres
    environment:
      PGPASSWORD: replicator  # for pg_basebackup and the WAL receiver's libpq
    command:
      - bash
      - -c
      - |
        set -e
        if [ ! -s "$$PGDATA/PG_VERSION" ]; then
          pg_basebackup -h db -U replicator -D "$$PGDATA" -R -X stream --checkpoint=fast
          chmod 700 "$$PGDATA"
        fi
        exec postgres -D "$$PGDATA" -c hot_standby=on
    volumes:
      - pgstandby:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U priordrive -d priordrive"]
      interval: 2s
      timeout: 3s
      retries: 60
  priordrive:
    build: .
    depends_on:
      db:
        condition: service_healthy
      db-standby:
        condition: service_healthy
    environment:
      PRIORDRIVE_DB: postgresql+psycopg://priordrive:priordrive@db:5432/priordrive
      PRIORDRIVE_DB_READ: postgresql+psycopg://priordrive:priordrive@db-standby:5432/priordrive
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
  pgstandby:
