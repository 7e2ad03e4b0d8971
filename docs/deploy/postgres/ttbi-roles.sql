-- Roles of a ttbi database (run once, by a superuser, on the database; docker-compose.yml does it at the first
-- start through docs/deploy/postgres/10-ttbi-roles.sh). psql variables: db, owner, app, and owner_password_file,
-- app_password_file (files holding the passwords: they are read here, never put on a command line).
--   owner (ttbi):    owns the database and its tables; `ttbi db upgrade` (the migrate job) runs as it.
--   app (ttbi_app):  the API and the workers; reads and writes rows, cannot change the schema or other roles.
-- Neither is a superuser, and neither may create databases or roles.
\set ON_ERROR_STOP on
\set owner_password `cat :'owner_password_file'`
\set app_password `cat :'app_password_file'`
CREATE ROLE :"owner" LOGIN NOSUPERUSER NOCREATEDB NOCREATEROLE PASSWORD :'owner_password';
CREATE ROLE :"app" LOGIN NOSUPERUSER NOCREATEDB NOCREATEROLE PASSWORD :'app_password';
ALTER DATABASE :"db" OWNER TO :"owner";
-- PostgreSQL 15 and later: the public schema belongs to the database's owner and only it may create in it.
ALTER SCHEMA public OWNER TO :"owner";
REVOKE ALL ON DATABASE :"db" FROM PUBLIC;
GRANT CONNECT, TEMPORARY ON DATABASE :"db" TO :"app";
REVOKE CREATE ON SCHEMA public FROM PUBLIC;
GRANT USAGE ON SCHEMA public TO :"app";
-- Every table and sequence the migrations create (as the owner) is the application's to use, not to alter.
ALTER DEFAULT PRIVILEGES FOR ROLE :"owner" IN SCHEMA public GRANT SELECT, INSERT, UPDATE, DELETE ON TABLES TO :"app";
ALTER DEFAULT PRIVILEGES FOR ROLE :"owner" IN SCHEMA public GRANT USAGE, SELECT ON SEQUENCES TO :"app";
