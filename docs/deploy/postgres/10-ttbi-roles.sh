#!/bin/sh
# First start of the postgres container (docker-entrypoint-initdb.d): the owner and application roles of ttbi, with
# the passwords of the compose secrets (ttbi-roles.sql reads the files; no password on a command line).
set -eu
psql --no-psqlrc --username "$POSTGRES_USER" --dbname "$POSTGRES_DB" \
  --set db="$POSTGRES_DB" --set owner=ttbi --set app=ttbi_app \
  --set owner_password_file=/run/secrets/ttbi_owner_password --set app_password_file=/run/secrets/ttbi_app_password \
  --file /etc/ttbi/ttbi-roles.sql
