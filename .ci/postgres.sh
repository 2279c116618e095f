#!/usr/bin/env bash
# Start a local PostgreSQL server for carma's Memory tests and print the URL to use.
#
#   eval "$(bash .ci/postgres.sh)"     # sets CARMA_TEST_POSTGRES_URL
#
# Installs Debian's postgresql when the server is missing, starts the cluster, creates the
# role and database carma_test (idempotent). Everything but the final export goes to stderr.
set -euo pipefail

PGUSER_NAME="${CARMA_PG_USER:-carma}"
PGPASS="${CARMA_PG_PASSWORD:-carma_test_pw}"
PGDB="${CARMA_PG_DB:-carma_test}"
PGPORT="${CARMA_PG_PORT:-5432}"

log() { echo "postgres.sh: $*" >&2; }

if ! command -v pg_ctlcluster >/dev/null 2>&1 || [ -z "$(ls /usr/lib/postgresql 2>/dev/null)" ]; then
    log "installing postgresql from Debian"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update >&2
    apt-get install -y postgresql >&2
fi

VERSION="$(ls /usr/lib/postgresql | sort -V | tail -n 1)"
if ! pg_lsclusters -h 2>/dev/null | awk '{print $1" "$2}' | grep -qx "$VERSION main"; then
    log "creating cluster $VERSION/main"
    pg_createcluster "$VERSION" main --port "$PGPORT" >&2
fi
if ! pg_lsclusters -h | awk -v v="$VERSION" '$1==v && $2=="main" {print $4}' | grep -q online; then
    log "starting cluster $VERSION/main"
    pg_ctlcluster "$VERSION" main start >&2
fi

psql_admin() { su postgres -c "psql -v ON_ERROR_STOP=1 -qAt -p $PGPORT $*"; }

for _ in $(seq 1 30); do
    if su postgres -c "pg_isready -q -p $PGPORT"; then break; fi
    sleep 0.5
done

if [ "$(psql_admin "-c \"SELECT 1 FROM pg_roles WHERE rolname='$PGUSER_NAME'\"")" != "1" ]; then
    log "creating role $PGUSER_NAME"
    psql_admin "-c \"CREATE ROLE $PGUSER_NAME LOGIN PASSWORD '$PGPASS' CREATEDB\"" >&2
else
    psql_admin "-c \"ALTER ROLE $PGUSER_NAME LOGIN PASSWORD '$PGPASS' CREATEDB\"" >&2
fi
if [ "$(psql_admin "-c \"SELECT 1 FROM pg_database WHERE datname='$PGDB'\"")" != "1" ]; then
    log "creating database $PGDB"
    psql_admin "-c \"CREATE DATABASE $PGDB OWNER $PGUSER_NAME\"" >&2
fi

echo "export CARMA_TEST_POSTGRES_URL=postgresql://$PGUSER_NAME:$PGPASS@127.0.0.1:$PGPORT/$PGDB"
