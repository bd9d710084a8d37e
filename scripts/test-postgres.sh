#!/usr/bin/env bash
# Starts a throw-away PostgreSQL server on a Unix socket in a temporary folder and
# prints the SQLAlchemy URL for it; stop with `scripts/test-postgres.sh stop DIR`.
set -euo pipefail
if [[ "${1:-}" == "stop" ]]; then
  PG=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -1)
  runuser_cmd=(); [[ $(id -u) -eq 0 ]] && runuser_cmd=(runuser -u postgres --)
  "${runuser_cmd[@]}" "$PG/pg_ctl" -D "$2/data" -m fast stop >/dev/null 2>&1 || true
  rm -rf "$2"; exit 0
fi
PG=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1) || true
[[ -n "${PG:-}" && -x "$PG/initdb" ]] || exit 1
DIR=$(mktemp -d /tmp/fortezza-pg.XXXXXX)
runuser_cmd=()
if [[ $(id -u) -eq 0 ]]; then chown postgres "$DIR"; runuser_cmd=(runuser -u postgres --); fi
"${runuser_cmd[@]}" "$PG/initdb" -D "$DIR/data" -A trust -U fortezza >/dev/null
"${runuser_cmd[@]}" "$PG/pg_ctl" -D "$DIR/data" -o "-k $DIR -c listen_addresses=''" -l "$DIR/log" -w start >/dev/null
echo "$DIR postgresql+psycopg://fortezza@/postgres?host=$DIR"
