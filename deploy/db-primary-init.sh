#!/bin/sh
# Run once by the postgis image when the primary's volume is first initialised (/docker-entrypoint-initdb.d):
# a replication role for the hot standby (docker-compose.yml `db-standby`) and a pg_hba line letting it stream.
# wal_level=replica and max_wal_senders=10 are PostgreSQL 15's defaults.
set -eu
psql -v ON_ERROR_STOP=1 -U "$POSTGRES_USER" -d "$POSTGRES_DB" \
  -c "CREATE ROLE replicator WITH REPLICATION LOGIN PASSWORD '$REPLICATION_PASSWORD'"
echo "host replication replicator all scram-sha-256" >> "$PGDATA/pg_hba.conf"
