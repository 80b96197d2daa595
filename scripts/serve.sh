#!/usr/bin/env bash
# Sets up .venv and starts the prior service on the embedded SQLite default (./priordrive.db).
# Extra arguments go to `priordrive serve` (e.g. --port 8080, --db postgresql+psycopg://...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "PriorDrive on http://127.0.0.1:8000 (docs at /docs). Create a key: .venv/bin/priordrive keys create --role vehicle --vehicle-id veh42" >&2
exec .venv/bin/priordrive serve "$@"
