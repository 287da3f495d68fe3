//! The use cases, shared by the command line and the service: what the configuration builds
//! (the reachability problem, the split settings), the verified value functions, and the
//! evaluation of Table I. `cli/` parses arguments and
//! prints, `service/` maps HTTP; both call these.

mod artifacts;
mod configured;
mod evaluate;
mod import;
mod results;
mod stored;
mod values;

pub use artifacts::Artifacts;
pub use configured::{configured_comfort_field, reach_problem, split_settings};
pub use evaluate::evaluate_test_events;
pub use import::store_import;
pub use results::{run_rows, save_run};
pub use stored::{best_seed, fingerprint, load_splits, scenarios, value_sha};
pub use values::{LoadedValue, ValueFunctions};
