//! The store of events, splits, evaluation runs, jobs and the replicas that serve them: one
//! API over two backends through sqlx's `Any` driver. SQLite (one file, WAL, a busy
//! timeout, foreign keys on) is the embedded default for one process; PostgreSQL is the
//! shared store of several replicas. Each backend has its own migrations with the same
//! schema (`migrations/sqlite/`, `migrations/postgres/`), embedded and applied at open.
//! Queries use `$n` placeholders, which both backends read; where the dialects differ, the
//! fragment comes from [`Backend`]. Repository functions take the store or a connection so
//! that they compose inside transactions.

pub mod artifact_sets;
pub mod evaluations;
pub mod events;
pub mod jobs;
pub mod replicas;
pub mod settings;
pub mod splits;
pub mod stats;

pub use settings::StoreConfig;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Executor};

/// The migrations of each backend, embedded in the binary.
static SQLITE_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");
static POSTGRES_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// Where the store lives: `sqlite://PATH` (a plain path means the same) or
/// `postgres://USER:PASSWORD@HOST:PORT/DATABASE` (also `postgresql://`).
#[derive(Clone, PartialEq, Eq)]
pub enum StoreUrl {
    /// An SQLite file.
    Sqlite(PathBuf),
    /// A PostgreSQL database (the URL as given).
    Postgres(String),
}

/// Why a store URL cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("`{url}` is not a store URL: {reason} (use sqlite://PATH or postgres://USER@HOST:PORT/DATABASE)")]
pub struct StoreUrlError {
    url: String,
    reason: &'static str,
}

impl std::str::FromStr for StoreUrl {
    type Err = StoreUrlError;

    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let fail = |reason| StoreUrlError { url: redact(url), reason };
        if let Some(path) = url.strip_prefix("sqlite://").or_else(|| url.strip_prefix("sqlite:")) {
            if path.is_empty() {
                return Err(fail("the SQLite path is empty"));
            }
            if path.contains('?') {
                return Err(fail("query parameters are not taken; the store sets its own"));
            }
            return Ok(Self::Sqlite(PathBuf::from(path)));
        }
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            let parsed = url::Url::parse(url).map_err(|_| fail("it does not parse as a URL"))?;
            if parsed.path().trim_start_matches('/').is_empty() {
                return Err(fail("it names no database"));
            }
            return Ok(Self::Postgres(url.to_owned()));
        }
        if url.contains("://") {
            return Err(fail("only sqlite and postgres are supported"));
        }
        if url.trim().is_empty() {
            return Err(fail("it is empty"));
        }
        Ok(Self::Sqlite(PathBuf::from(url)))
    }
}

/// `url` with any password replaced by `***`.
fn redact(url: &str) -> String {
    match url::Url::parse(url) {
        Ok(mut u) if u.password().is_some() => {
            let _ = u.set_password(Some("***"));
            u.to_string()
        }
        _ => url.to_owned(),
    }
}

impl fmt::Display for StoreUrl {
    /// The URL, password redacted: safe for logs and error messages.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sqlite(path) => write!(f, "sqlite://{}", path.display()),
            Self::Postgres(url) => f.write_str(&redact(url)),
        }
    }
}

impl fmt::Debug for StoreUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "StoreUrl({self})")
    }
}

impl serde::Serialize for StoreUrl {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Sqlite(path) => s.serialize_str(&format!("sqlite://{}", path.display())),
            Self::Postgres(url) => s.serialize_str(url),
        }
    }
}

impl<'de> serde::Deserialize<'de> for StoreUrl {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl StoreUrl {
    /// Which backend it names.
    pub fn backend(&self) -> Backend {
        match self {
            Self::Sqlite(_) => Backend::Sqlite,
            Self::Postgres(_) => Backend::Postgres,
        }
    }

    /// The SQLite file, for an SQLite store.
    pub fn sqlite_path(&self) -> Option<&Path> {
        match self {
            Self::Sqlite(path) => Some(path),
            Self::Postgres(_) => None,
        }
    }
}

/// The two backends, and the SQL fragments in which they differ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// SQLite: one process.
    Sqlite,
    /// PostgreSQL: shared by replicas.
    Postgres,
}

impl Backend {
    /// Its name, as metrics and `/v1/artifacts` show it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sqlite => "sqlite",
            Self::Postgres => "postgres",
        }
    }

    /// The database's clock `seconds` from now (negative: ago) as the store's timestamp text,
    /// `2026-12-15T11:30:00.123Z` in UTC (text compares in time order).
    pub(crate) fn now_plus(self, seconds: f64) -> String {
        match self {
            Self::Sqlite => format!("strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '{seconds:+.3} seconds')"),
            Self::Postgres => format!(
                "to_char((now() + interval '{seconds:.3} seconds') AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')"
            ),
        }
    }

    /// The database's clock now, as timestamp text.
    pub(crate) fn now(self) -> String {
        self.now_plus(0.0)
    }

    /// Opens a transaction that writes, serialised with every other such transaction: SQLite
    /// takes the write lock at once (`BEGIN IMMEDIATE`), PostgreSQL a transaction-scoped
    /// advisory lock.
    pub(crate) async fn begin_write(self, pool: &AnyPool) -> Result<sqlx::Transaction<'static, sqlx::Any>, StoreError> {
        match self {
            Self::Sqlite => Ok(pool.begin_with("BEGIN IMMEDIATE").await?),
            Self::Postgres => {
                let mut tx = pool.begin().await?;
                sqlx::query("SELECT pg_advisory_xact_lock(7355608)").execute(&mut *tx).await?;
                Ok(tx)
            }
        }
    }

    /// The locking clause of a job claim: PostgreSQL skips rows other replicas hold; SQLite
    /// has one writer at a time and no such clause.
    pub(crate) fn skip_locked(self) -> &'static str {
        match self {
            Self::Sqlite => "",
            Self::Postgres => " FOR UPDATE SKIP LOCKED",
        }
    }
}

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database cannot be opened or created.
    #[error("cannot open the store {url}: {source}")]
    Open {
        /// The store (password redacted).
        url: String,
        /// The cause.
        source: sqlx::Error,
    },
    /// A migration failed (for example a database written by a newer cyclesafe).
    #[error("cannot migrate the store {url}: {source}")]
    Migrate {
        /// The store (password redacted).
        url: String,
        /// The cause.
        source: sqlx::migrate::MigrateError,
    },
    /// A query failed.
    #[error("store query failed: {0}")]
    Query(#[from] sqlx::Error),
    /// A job's lease passed to another replica before this one could record its end.
    #[error("job {0} is no longer held by this replica (its lease expired and another replica took it over)")]
    LeaseLost(String),
    /// Stored data is not what the schema promises.
    #[error("store holds invalid data: {0}")]
    Corrupt(String),
}

impl StoreError {
    /// Whether another try may succeed: the database was away (restarting, a connection
    /// lost, the pool waiting for one), not the query or the data wrong.
    pub fn is_transient(&self) -> bool {
        let Self::Query(e) = self else { return false };
        match e {
            sqlx::Error::Io(_) | sqlx::Error::PoolTimedOut => true,
            // SQLSTATE class 08 (connection exception) and 57P (the server shutting down or
            // starting up).
            sqlx::Error::Database(d) => d.code().is_some_and(|c| c.starts_with("08") || c.starts_with("57P")),
            _ => false,
        }
    }
}

/// Runs `attempt` until it succeeds or fails for good, retrying transient errors
/// ([`StoreError::is_transient`]) with waits of 0.25 s, 0.5 s, ... (at most 4 s), waiting at
/// most `patience` in all (the one policy, [`crate::retry`]): what the background work of a
/// replica does while its database restarts.
pub async fn retrying<T, F, Fut>(what: &str, patience: std::time::Duration, attempt: F) -> Result<T, StoreError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, StoreError>>,
{
    let policy = crate::retry::Policy {
        first: std::time::Duration::from_millis(250),
        longest: std::time::Duration::from_secs(4),
        patience,
    };
    crate::retry::retrying(&format!("store, {what}"), policy, StoreError::is_transient, attempt).await
}

/// An open, migrated store.
#[derive(Clone, Debug)]
pub struct Store {
    pool: AnyPool,
    url: StoreUrl,
}

impl Store {
    /// Opens and migrates the store at `url`; an SQLite file (and its folder) is created if
    /// needed, a PostgreSQL database must exist.
    pub async fn open(url: &StoreUrl) -> Result<Self, StoreError> {
        sqlx::any::install_default_drivers();
        let open_err = |source| StoreError::Open { url: url.to_string(), source };
        let (options, pool) = match url {
            StoreUrl::Sqlite(path) => {
                if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent).map_err(|e| open_err(sqlx::Error::Io(e)))?;
                }
                let options: AnyConnectOptions =
                    format!("sqlite://{}?mode=rwc", path.display()).parse().map_err(open_err)?;
                let pool = AnyPoolOptions::new().max_connections(4).after_connect(|conn, _| {
                    Box::pin(async move {
                        conn.execute(
                            "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; PRAGMA busy_timeout = 10000; \
                             PRAGMA foreign_keys = ON;",
                        )
                        .await?;
                        Ok(())
                    })
                });
                (options, pool)
            }
            StoreUrl::Postgres(text) => {
                let options: AnyConnectOptions = without_statement_cache(text).parse().map_err(open_err)?;
                let pool = AnyPoolOptions::new().max_connections(8).acquire_timeout(Duration::from_secs(10));
                (options, pool)
            }
        };
        let pool = pool.connect_with(options).await.map_err(open_err)?;
        let migrator = match url.backend() {
            Backend::Sqlite => &SQLITE_MIGRATOR,
            Backend::Postgres => &POSTGRES_MIGRATOR,
        };
        migrator.run(&pool).await.map_err(|source| StoreError::Migrate { url: url.to_string(), source })?;
        Ok(Self { pool, url: url.clone() })
    }

    /// Whether the database answers a query.
    pub async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query_scalar::<_, i64>("SELECT 1").fetch_one(&self.pool).await?;
        Ok(())
    }

    /// The connection pool (for the store's modules and tests).
    pub fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// Where it is.
    pub fn url(&self) -> &StoreUrl {
        &self.url
    }

    /// Its backend.
    pub fn backend(&self) -> Backend {
        self.url.backend()
    }

    /// Closes every connection (checkpointing SQLite's WAL).
    pub async fn close(self) {
        self.pool.close().await;
    }
}

/// `url` with PostgreSQL's statement cache off (unless the URL sets it): sqlx 0.8's `Any`
/// driver binds a NULL real as `float4`, and a statement cached with that parameter type then
/// rejects the `float8` of the next non-NULL value ("incorrect binary data format").
fn without_statement_cache(url: &str) -> String {
    match url::Url::parse(url) {
        Ok(mut u) if !u.query_pairs().any(|(k, _)| k == "statement-cache-capacity") => {
            u.query_pairs_mut().append_pair("statement-cache-capacity", "0");
            u.to_string()
        }
        _ => url.to_owned(),
    }
}

/// A boolean column (0 or 1 in both backends).
pub(crate) fn flag(value: bool) -> i64 {
    i64::from(value)
}

/// `($1, $2, ..), ($k+1, ..)`: the placeholders of `rows` rows of `columns` values each, for
/// a multi-row `VALUES` (sqlx's query builder writes `?` for the `Any` driver, which
/// PostgreSQL does not read).
pub(crate) fn placeholders(rows: usize, columns: usize) -> String {
    (0..rows)
        .map(|r| {
            let row: Vec<String> = (1..=columns).map(|c| format!("${}", r * columns + c)).collect();
            format!("({})", row.join(", "))
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    use super::*;

    /// A database that is away is waited for; a wrong query fails at once.
    #[tokio::test]
    async fn only_transient_errors_are_retried() {
        assert!(StoreError::Query(sqlx::Error::PoolTimedOut).is_transient());
        assert!(!StoreError::Query(sqlx::Error::RowNotFound).is_transient());
        assert!(!StoreError::Corrupt("x".into()).is_transient());
        let tries = AtomicUsize::new(0);
        let away_twice = retrying("test", Duration::from_secs(10), || async {
            match tries.fetch_add(1, Ordering::SeqCst) {
                0 | 1 => Err(StoreError::Query(sqlx::Error::PoolTimedOut)),
                n => Ok(n),
            }
        })
        .await;
        assert_eq!(away_twice.unwrap(), 2, "third try succeeds");
        tries.store(0, Ordering::SeqCst);
        let wrong = retrying("test", Duration::from_secs(10), || async {
            tries.fetch_add(1, Ordering::SeqCst);
            Err::<(), _>(StoreError::Query(sqlx::Error::RowNotFound))
        })
        .await;
        assert!(matches!(wrong, Err(StoreError::Query(sqlx::Error::RowNotFound))));
        assert_eq!(tries.load(Ordering::SeqCst), 1, "not retried");
        let patience = retrying("test", Duration::from_millis(300), || async {
            Err::<(), _>(StoreError::Query(sqlx::Error::PoolTimedOut))
        })
        .await;
        assert!(patience.is_err(), "gives up after its patience");
    }
}
