//! cyclesafe: letting automated vehicles pass and follow cyclists safely.
//!
//! Layers, from the bottom up (docs/architecture.md):
//! - [`settings`]: what every module's settings share (the error naming the key).
//! - [`reach`]: the Hamilton-Jacobi reachability solver and value-function queries (pure
//!   numerics; no I/O).
//! - [`data`]: cyclist events: the SPMD importer and the synthetic generator.
//! - [`jobs`]: jobs as the domain sees them: what they do, their kinds' registry, claims.
//! - [`store`]: the store (SQLite or PostgreSQL) of events, splits, runs and jobs.
//! - [`comfort`]: the cyclist-comfort autoencoder and the comfort map (ONNX).
//! - [`nn`]: the MLP (forward, backward, Adam on `ndarray`) of the autoencoder and the Q-networks.
//! - [`nav`]: navigation episodes, the DQN policies and the HJ safety filter.
//! - [`eval`]: the evaluation of docs/model.md section 7 (Table I).
//! - [`onnx`]: ONNX export and ONNX Runtime inference.
//! - [`artifact`]: value functions on disk (NumPy `.npy` + JSON sidecar, hashed and checked).
//! - [`plot`]: pictures (value-function slices, events, training curves).
//! - [`config`]: the configuration's layers, assembled from the modules' settings.
//! - [`app`]: the use cases both shells call, and the process's context.
//! - [`service`]: the HTTP service.
//! - [`cli`]: the command-line interface.

pub mod app;
pub mod artifact;
pub mod cli;
pub mod comfort;
pub mod config;
pub mod cpu;
pub mod data;
pub mod eval;
pub mod jobs;
pub mod nav;
pub mod nn;
pub mod onnx;
pub mod plot;
pub mod reach;
pub mod retry;
pub mod service;
pub mod settings;
pub mod store;
