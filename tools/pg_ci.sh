#!/usr/bin/env bash
# Start a local PostgreSQL server for the historian/audit adapter tests (CI and developers).
#
# Installs Debian's `postgresql` if it is missing, starts the newest installed cluster (creating
# `main` if there is none), creates a fresh role and database `prosumer_test` with a random
# password, and prints one line on stdout:
#     export PROSUMER_TEST_PG_URL=postgresql+psycopg://prosumer_test:…@127.0.0.1:PORT/prosumer_test
# The same line is written to $PG_ENV_FILE (default /tmp/prosumer_test_pg.env). Everything else
# goes to stderr, so callers can do:   eval "$(bash tools/pg_ci.sh)"
# Needs root (apt-get, runuser). Idempotent: a running cluster is reused; the test database is
# dropped and created again on every call.
set -euo pipefail

ENV_FILE="${PG_ENV_FILE:-/tmp/prosumer_test_pg.env}"
ROLE=prosumer_test
DB=prosumer_test
say() { echo "pg_ci: $*" >&2; }

if [ "$(id -u)" -ne 0 ]; then
  say "must run as root (installs packages, manages the cluster)"; exit 1
fi

if ! ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1 || ! command -v pg_ctlcluster >/dev/null; then
  say "installing postgresql from Debian packages"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq postgresql >&2
fi

VERSION="$(ls /usr/lib/postgresql | sort -V | tail -n 1)"
[ -n "$VERSION" ] || { say "no PostgreSQL version found under /usr/lib/postgresql"; exit 1; }
if ! pg_lsclusters -h | awk -v v="$VERSION" '$1 == v && $2 == "main"' | grep -q .; then
  say "creating cluster $VERSION/main"
  pg_createcluster "$VERSION" main >&2
fi
STATUS="$(pg_lsclusters -h | awk -v v="$VERSION" '$1 == v && $2 == "main" {print $4}')"
PORT="$(pg_lsclusters -h | awk -v v="$VERSION" '$1 == v && $2 == "main" {print $3}')"
if [ "$STATUS" != "online" ]; then
  say "starting cluster $VERSION/main on port $PORT"
  pg_ctlcluster "$VERSION" main start >&2
fi
for _ in $(seq 1 60); do
  if pg_isready -q -h 127.0.0.1 -p "$PORT"; then break; fi
  sleep 0.5
done
pg_isready -h 127.0.0.1 -p "$PORT" >&2 || { say "server not ready on port $PORT"; exit 1; }

PASSWORD="$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')"
psql_pg() { runuser -u postgres -- psql -v ON_ERROR_STOP=1 -q -p "$PORT" "$@" >&2; }
psql_pg -d postgres -c "DROP DATABASE IF EXISTS $DB WITH (FORCE)"
psql_pg -d postgres <<SQL
DO \$\$ BEGIN
  IF NOT EXISTS (SELECT 1 FROM pg_roles WHERE rolname = '$ROLE') THEN
    CREATE ROLE $ROLE LOGIN;
  END IF;
END \$\$;
ALTER ROLE $ROLE WITH LOGIN PASSWORD '$PASSWORD';
SQL
psql_pg -d postgres -c "CREATE DATABASE $DB OWNER $ROLE"

LINE="export PROSUMER_TEST_PG_URL=postgresql+psycopg://$ROLE:$PASSWORD@127.0.0.1:$PORT/$DB"
umask 077
echo "$LINE" > "$ENV_FILE"
say "PostgreSQL $VERSION ready on 127.0.0.1:$PORT, database $DB (URL also in $ENV_FILE)"
echo "$LINE"
