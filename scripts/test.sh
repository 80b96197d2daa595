#!/usr/bin/env bash
# The whole test suite: sets up .venv, installs PostgreSQL 15 + PostGIS 3 and Chromium when missing, starts a throwaway
# cluster on a free local port, runs ruff (lint + format check) and mypy, then pytest against the cluster (and
# the embedded SQLite default), stops the cluster. tests/test_read_replicas.py starts its own primary + hot standby
# pair with the same binaries (tests/pgcluster.py: pg_basebackup -R on loopback).
# Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh

PGBIN=/usr/lib/postgresql/15/bin
if [ ! -x "$PGBIN/initdb" ] || [ ! -f /usr/share/postgresql/15/extension/postgis.control ]; then
  echo "installing postgresql-15-postgis-3 ..." >&2
  export DEBIAN_FRONTEND=noninteractive
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq postgresql-15 postgresql-15-postgis-3 >/dev/null
fi

# Debian's Chromium for the viewer's browser test (Playwright drives it; no browser is ever downloaded).
if [ ! -x /usr/bin/chromium ]; then
  echo "installing chromium ..." >&2
  export DEBIAN_FRONTEND=noninteractive
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq chromium chromium-driver >/dev/null
fi

# initdb/pg_ctl refuse to run as root: run them as the postgres user on a folder it owns.
RUNAS=()
if [ "$(id -u)" -eq 0 ]; then
  id postgres >/dev/null 2>&1 || useradd --system --home /var/lib/postgresql postgres
  RUNAS=(runuser -u postgres --)
fi
PGDIR=$(mktemp -d /tmp/priordrive-pg.XXXXXX)
chmod 755 "$PGDIR"
[ "$(id -u)" -eq 0 ] && chown postgres "$PGDIR"
PORT=$(.venv/bin/python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

cleanup() {
  "${RUNAS[@]}" "$PGBIN/pg_ctl" -D "$PGDIR/data" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$PGDIR"
}
trap cleanup EXIT

"${RUNAS[@]}" "$PGBIN/initdb" -D "$PGDIR/data" -U postgres --auth=trust -E UTF8 >/dev/null
"${RUNAS[@]}" "$PGBIN/pg_ctl" -D "$PGDIR/data" -l "$PGDIR/log" -w \
  -o "-p $PORT -k $PGDIR -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off -c full_page_writes=off" start >/dev/null
"${RUNAS[@]}" "$PGBIN/createdb" -h 127.0.0.1 -p "$PORT" -U postgres priordrive_test

export PRIORDRIVE_TEST_PG_URL="postgresql+psycopg://postgres@127.0.0.1:$PORT/priordrive_test"
export PRIORDRIVE_DATA_DIR="${PRIORDRIVE_DATA_DIR:-$(cd .. && pwd)/shared/data}"
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy .
.venv/bin/python -m pytest -q "$@"
