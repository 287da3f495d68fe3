-- In PostgreSQL's 0001_store.sql: the schema starts at SQLite's migration 4, so that both
-- backends number the same schema alike.
SELECT 1;
