//! One admission for every door (docs/architecture.md, "Jobs"): `POST /v1/jobs`,
//! `cyclesafe jobs submit` and anything else that queues a job call [`Door::admit`], so the
//! same request meets the same checks, the same queue bound, the same artifact-set pin and
//! the same words everywhere. A sweep's children are planned at admission and counted
//! against the bound there, and until the sweep has enqueued them they count against every
//! later admission too; the sweep then enqueues them without asking again (they were
//! admitted with it).

use std::collections::BTreeMap;
use std::fmt;
use std::future::Future;

use super::kinds::{JobKind, JobSpec};
use super::sweep::Sweep;
use crate::app::user_files::ImportRoots;
use crate::config::Config;
use crate::reach::ValueFunctionName;
use crate::store::{Store, StoreError, artifact_sets, jobs};

/// Why a job was not queued: the field at fault, where there is one, and what is wrong. Shown
/// as `field: message` by every door: the HTTP API answers it with the status of its
/// variant (and the field in the body), the command line prints it.
#[derive(Debug)]
pub enum Refusal {
    /// A field has a bad value (HTTP 422).
    Invalid { field: &'static str, message: String },
    /// Something the request names does not exist, or may not be read (HTTP 404).
    NotFound { field: &'static str, message: String },
    /// It names a job of another kind (HTTP 409).
    Conflict { field: &'static str, message: String },
    /// The queue of its kind is full (HTTP 429).
    QueueFull(String),
    /// The checks could not run now: the CPU they take is busy (HTTP 429).
    Busy(String),
    /// The checks failed (a panic in them): a failure of the process, not of the request
    /// (HTTP 500).
    Internal(String),
    /// The store did not answer (HTTP 503 or 500, as any store error).
    Store(StoreError),
}

impl Refusal {
    /// A field with a bad value.
    pub fn invalid(field: &'static str, message: impl Into<String>) -> Self {
        Self::Invalid { field, message: message.into() }
    }

    /// The field at fault, if one is.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            Self::Invalid { field, .. } | Self::NotFound { field, .. } | Self::Conflict { field, .. } => Some(field),
            Self::QueueFull(_) | Self::Busy(_) | Self::Internal(_) | Self::Store(_) => None,
        }
    }

    /// What is wrong, in the words every door shows.
    pub fn message(&self) -> String {
        match self {
            Self::Invalid { message, .. } | Self::NotFound { message, .. } | Self::Conflict { message, .. } => {
                message.clone()
            }
            Self::QueueFull(m) | Self::Busy(m) | Self::Internal(m) => m.clone(),
            Self::Store(e) => e.to_string(),
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.field() {
            Some(field) => write!(f, "{field}: {}", self.message()),
            None => f.write_str(&self.message()),
        }
    }
}

impl std::error::Error for Refusal {}

impl From<StoreError> for Refusal {
    fn from(e: StoreError) -> Self {
        Self::Store(e)
    }
}

/// Where CPU-bound checks run (reading and checking users' policy files): a server's CPU
/// gate, shared with its requests, or [`Unbounded`] on the command line.
pub trait Gate: Sync {
    /// Runs `work` off the async threads; `Busy` when the gate turns it away.
    fn blocking<T: Send + 'static>(
        &self,
        what: &'static str,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> impl Future<Output = Result<T, Refusal>> + Send;
}

/// A gate that never turns work away (one operator's command).
pub struct Unbounded;

impl Gate for Unbounded {
    async fn blocking<T: Send + 'static>(
        &self,
        what: &'static str,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, Refusal> {
        tokio::task::spawn_blocking(work).await.map_err(|e| Refusal::Internal(format!("{what}: {e}")))
    }
}

/// Which artifact set a job that needs one (an evaluation of what is served) runs with.
#[derive(Clone, Debug)]
pub enum Pin<'a> {
    /// A serving replica's: the set it serves now, with the value functions that set holds.
    Served { set: &'a str, functions: Vec<ValueFunctionName> },
    /// No process that serves (the command line): the set live replicas serve (the newest
    /// published among them when they serve several), so that one of them claims it; none
    /// when no replica is live (the first to start runs it with the set it serves). Its
    /// value functions are the configured ones.
    Live,
}

/// What a door lends the admission.
pub struct Door<'a, G: Gate> {
    /// The process's configuration.
    pub config: &'a Config,
    /// The store the queue is in.
    pub store: &'a Store,
    /// The import roots, which the files a job names must lie below.
    pub import_roots: &'a ImportRoots,
    /// The number of discrete actions (users' policies must score each).
    pub actions: usize,
    /// The artifact set pinned jobs run with.
    pub pin: Pin<'a>,
    /// Where the CPU-bound checks run.
    pub gate: &'a G,
}

impl<G: Gate> Door<'_, G> {
    /// Checks `spec` and queues it: its id, or why not. The kind's own checks (against the
    /// configuration, then its admission's look at the store and files), then the queue's
    /// bound over what it plans, then the pin.
    pub async fn admit(&self, spec: JobSpec) -> Result<String, Refusal> {
        let spec = spec.normalized();
        spec.check(self.config).map_err(|(field, message)| Refusal::invalid(field, message))?;
        let spec = spec.admit(self).await?;
        let max = i64::try_from(self.config.service.max_queued_jobs).unwrap_or(i64::MAX);
        self.fits(&spec.planned(self.config), max).await?;
        let artifact_set = if spec.pinned_to_artifact_set() { self.pinned().await? } else { None };
        let parameters = spec.parameters();
        jobs::create_bounded(self.store, spec.new_job(&parameters), artifact_set.as_deref(), max).await?.ok_or_else(
            || {
                Refusal::QueueFull(format!(
                    "{max} {} jobs are already queued (service.max_queued_jobs); retry once some have run",
                    spec.kind().as_str()
                ))
            },
        )
    }

    /// The value functions an evaluation of what is served can be scored by.
    pub(super) fn functions(&self) -> Vec<ValueFunctionName> {
        match &self.pin {
            Pin::Served { functions, .. } => functions.clone(),
            Pin::Live => crate::app::configured::value_function_names(self.config),
        }
    }

    /// The artifact set a pinned job runs with (none: whichever a replica serves when it
    /// claims the job).
    async fn pinned(&self) -> Result<Option<String>, Refusal> {
        match &self.pin {
            Pin::Served { set, .. } => Ok(Some((*set).to_owned())),
            Pin::Live => {
                let window = 3.0 * self.config.service.job_lease_s;
                let served: Vec<String> = crate::store::replicas::live(self.store, window)
                    .await?
                    .into_iter()
                    .map(|r| r.artifact_set)
                    .collect();
                if served.is_empty() {
                    return Ok(None);
                }
                // Newest first: the first published set some live replica serves.
                let published = artifact_sets::list(self.store, 1000).await?;
                let newest = published.into_iter().map(|s| s.id).find(|id| served.contains(id));
                Ok(Some(newest.unwrap_or_else(|| served[0].clone())))
            }
        }
    }

    /// The sweep job an evaluation names: a UUID of a sweep in the store; its id (spelled
    /// as the store keeps it) and its request.
    pub(super) async fn sweep(&self, id: &str) -> Result<(String, Sweep), Refusal> {
        let id = uuid::Uuid::parse_str(id)
            .map(|u| u.hyphenated().to_string())
            .map_err(|_| Refusal::invalid("sweep", "not a job id (a UUID)"))?;
        match jobs::get(self.store, &id).await? {
            Some(j) => match JobSpec::of(&j) {
                Ok(JobSpec::Sweep(sweep)) => Ok((id, sweep)),
                Ok(_) => Err(Refusal::Conflict {
                    field: "sweep",
                    message: format!("job {id} is a {} job, not a sweep", j.kind),
                }),
                Err(e) => Err(Refusal::Conflict { field: "sweep", message: format!("job {id} cannot be read: {e}") }),
            },
            None => Err(Refusal::NotFound { field: "sweep", message: format!("no job {id}") }),
        }
    }

    /// Users' policies of an evaluation, checked now from their bytes alone (each file below
    /// an import root, one answer for "not there" and "not allowed" as for imports, and a
    /// plain MLP of the contract's shape) so that a bad file is refused at once rather than
    /// failing the job. Nothing runs a user's model here: the job probes it in a child
    /// process. The job keeps the paths as given: whoever runs it resolves them below its
    /// own roots.
    pub(super) async fn policies(
        &self,
        policies: BTreeMap<String, String>,
    ) -> Result<BTreeMap<String, String>, Refusal> {
        use crate::app::custom_policy::{PolicyError, PolicyFile};
        if policies.is_empty() {
            return Ok(policies);
        }
        let (roots, actions) = (self.import_roots.clone(), self.actions);
        let checked = self
            .gate
            .blocking("checking the policies", move || {
                PolicyFile::read_below_roots(&policies, &roots, actions).map(|_| policies)
            })
            .await?;
        checked.map_err(|e| match e {
            PolicyError::NotFound(name) => Refusal::NotFound {
                field: "policies",
                message: format!(
                    "{name}: no file there: it must exist below one of the import roots (service.import_roots)"
                ),
            },
            PolicyError::Invalid(m) => Refusal::invalid("policies", m),
        })
    }

    /// Refuses `coming` (a job, or the children a sweep plans) when, beside the jobs of its
    /// kinds already queued and the children that admitted sweeps have still to enqueue, it
    /// would take a queue past its bound. (Two submissions at the same instant can both pass
    /// this look; the insert itself then keeps the bound on what is queued.)
    async fn fits(&self, coming: &[JobSpec], max: i64) -> Result<(), Refusal> {
        let mut by_kind: BTreeMap<&'static str, i64> = BTreeMap::new();
        for job in coming {
            *by_kind.entry(job.kind().as_str()).or_default() += 1;
        }
        let queued = jobs::queued_by_kind(self.store).await?;
        let reserved = self.reserved().await?;
        for (kind, n) in by_kind {
            let already = queued.get(kind).copied().unwrap_or(0) + reserved.get(kind).copied().unwrap_or(0);
            if already + n > max {
                let what = if coming.len() == 1 && n == 1 {
                    format!("{max} {kind} jobs are already queued or planned by sweeps")
                } else {
                    format!("the sweep plans {n} {kind} jobs and {already} are already queued or planned")
                };
                return Err(Refusal::QueueFull(format!(
                    "{what}, past the bound of {max} (service.max_queued_jobs); retry once some have run"
                )));
            }
        }
        Ok(())
    }

    /// The children that admitted sweeps (queued or running) plan and have not enqueued yet,
    /// by kind: they were admitted with their sweep and count against the bound.
    async fn reserved(&self) -> Result<BTreeMap<&'static str, i64>, Refusal> {
        let mut out: BTreeMap<&'static str, i64> = BTreeMap::new();
        for sweep in jobs::active_of_kind(self.store, JobKind::Sweep.as_str()).await? {
            let Ok(spec @ JobSpec::Sweep(_)) = JobSpec::of(&sweep) else { continue };
            let mut pending = spec.planned(self.config);
            for child in jobs::children(self.store, &sweep.id).await? {
                let child = JobSpec::of(&child);
                if let Some(k) = pending.iter().position(|p| child.as_ref().is_ok_and(|c| c == p)) {
                    pending.swap_remove(k);
                }
            }
            for job in pending {
                *out.entry(job.kind().as_str()).or_default() += 1;
            }
        }
        Ok(out)
    }
}
