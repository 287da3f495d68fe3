//! The use cases, shared by the command line and the service: what the configuration builds
//! (the reachability problem, the split settings), the precompute of the artifacts (value
//! functions, comfort model, policies), the verified artifact set, the evaluation of Table I
//! and the import of events. `cli/` parses arguments and prints, `service/` maps HTTP; both
//! call these.

pub mod answers;
mod artifacts;
pub mod child;
mod comfort_model;
mod configured;
pub mod context;
pub mod custom_policy;
mod evaluate;
pub mod filter_check;
pub mod import;
pub mod inputs;
pub mod jobs;
pub mod policies;
pub mod precompute;
pub mod progress;
pub mod recommend;
mod results;
pub mod scenes;
pub mod sets;
mod stored;
pub mod trajectory;
pub mod user_files;
mod values;

pub use artifacts::{ArtifactSet, Artifacts, MissingPart};
pub use configured::{configured_comfort_field, reach_problem, split_settings, value_horizon};
pub use context::Context;
pub use custom_policy::CustomPolicy;
pub use evaluate::{Contestants, evaluate_scenarios, evaluate_test_events, split_scenes};
pub use import::store_import;
pub use precompute::{PrecomputeOptions, precompute};
pub use results::{run_rows, save_run};
pub use stored::{best_seed, fingerprint, scenarios, value_sha};
pub use values::{LoadedValue, ValueFunctions};
