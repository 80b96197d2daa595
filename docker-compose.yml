# PriorDrive with PostGIS. `docker compose up` starts the database and the service on :8000.
# Keys: docker compose exec priordrive priordrive keys create --role vehicle --vehicle-id veh42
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
    ports:
      - "8000:8000"
volumes:
  pgdata:
