//! One context per process (docs/architecture.md, "One context per process"): the
//! configuration, one async runtime and the store, opened once on first use, that the
//! command line builds at start and hands to every use case. No use case opens the store or
//! builds a runtime itself.

use std::future::Future;

use anyhow::{Context as _, Result};

use crate::config::Config;
use crate::store::Store;
use crate::store::events::StoredEvent;

/// What a process's use cases share.
pub struct Context {
    config: Config,
    runtime: tokio::runtime::Runtime,
    store: tokio::sync::OnceCell<Store>,
}

impl Context {
    /// The context of `config`: its runtime now (one worker per core), its store when first
    /// asked for.
    pub fn new(config: Config) -> Result<Self> {
        let runtime =
            tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
        Ok(Self { config, runtime, store: tokio::sync::OnceCell::new() })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Runs `work` to completion on the context's runtime (from outside it).
    pub fn block_on<F: Future>(&self, work: F) -> F::Output {
        self.runtime.block_on(work)
    }

    /// The store of `store.url`, opened (and migrated) on the first call.
    pub async fn store(&self) -> Result<&Store> {
        self.store
            .get_or_try_init(|| Store::open(&self.config.store.url))
            .await
            .with_context(|| format!("opening the store {}", self.config.store.url))
    }

    /// The train, validation and test events of the store.
    pub fn splits(&self) -> Result<[Vec<StoredEvent>; 3]> {
        self.block_on(async { super::jobs::load_splits(self.store().await?).await })
    }

    /// Closes the store (if it was opened) and stops the runtime, giving work still on its
    /// blocking pool `grace` to end (a job left running stays `processing`, to be queued
    /// again or taken over).
    pub fn close(mut self, grace: std::time::Duration) {
        if let Some(store) = self.store.take() {
            self.runtime.block_on(store.close());
        }
        self.runtime.shutdown_timeout(grace);
    }
}
