//! Zenoh key expressions of a vega cluster, as plain strings (this crate does not depend on zenoh).
//!
//! Everything lives under one prefix per cluster, `vega/<cluster>`:
//!
//! | key | what | who writes |
//! |---|---|---|
//! | `vega/<cluster>/job/<job>/spec` | the job spec (TOML) | coordinator |
//! | `vega/<cluster>/job/<job>/lease` | lease announcements of the job | coordinator |
//! | `vega/<cluster>/job/<job>/progress/<shard>` | progress of one shard (frames done) | worker |
//! | `vega/<cluster>/job/<job>/done/<shard>` | completion of one shard (digest, counts) | worker |
//! | `vega/<cluster>/job/<job>/shard/<shard>` | the finished shard's bytes, served in chunks (pull) | coordinator |
//! | `vega/<cluster>/worker/<worker>` | a worker's liveliness token | worker |
//! | `vega/<cluster>/coord/submit` | RPC: submit a job | coordinator (queryable) |
//! | `vega/<cluster>/coord/lease` | RPC: ask for a shard lease | coordinator (queryable) |
//! | `vega/<cluster>/coord/renew` | RPC: renew a lease (with progress) | coordinator (queryable) |
//! | `vega/<cluster>/coord/complete` | RPC: report a finished shard | coordinator (queryable) |
//! | `vega/<cluster>/coord/status` | RPC: job / cluster status | coordinator (queryable) |
//! | `vega/<cluster>/coord/cancel` | RPC: cancel a job | coordinator (queryable) |
//! | `vega/<cluster>/coord/pull` | RPC: fetch (a chunk of) a finished shard | coordinator (queryable) |
//!
//! `<shard>` is the shard index written with at least five digits (`00042`), as in the shard file names
//! `shard-00042.mcap`. Cluster names, job ids and worker ids are single key segments: non-empty, without
//! `/`, and without Zenoh's special characters (`* $ ? #`); check them once with [`check_segment`] where
//! they enter the system (configuration, job submission). The builders below do not re-check.

use crate::ProtoError;

/// Root of every vega key.
pub const ROOT: &str = "vega";

/// Checks that `s` can be used as one literal key-expression segment.
pub fn check_segment(s: &str) -> Result<(), ProtoError> {
    let bad = |why| Err(ProtoError::InvalidKeySegment { segment: s.to_string(), why });
    if s.is_empty() {
        return bad("it is empty");
    }
    if s.contains('/') {
        return bad("it contains '/'");
    }
    if s.chars().any(|c| matches!(c, '*' | '$' | '?' | '#')) {
        return bad("it contains one of the Zenoh special characters * $ ? #");
    }
    if s.chars().any(|c| c.is_control() || c.is_whitespace()) {
        return bad("it contains whitespace or a control character");
    }
    Ok(())
}

/// A shard index as a key segment (`42` → `"00042"`).
pub fn shard_segment(shard: u32) -> String {
    format!("{shard:05}")
}

/// `vega/<cluster>`.
pub fn cluster_prefix(cluster: &str) -> String {
    format!("{ROOT}/{cluster}")
}

/// `vega/<cluster>/job/<job>`.
pub fn job_prefix(cluster: &str, job: &str) -> String {
    format!("{ROOT}/{cluster}/job/{job}")
}

/// `vega/<cluster>/job/<job>/spec`.
pub fn job_spec(cluster: &str, job: &str) -> String {
    format!("{}/spec", job_prefix(cluster, job))
}

/// `vega/<cluster>/job/<job>/lease`.
pub fn job_lease(cluster: &str, job: &str) -> String {
    format!("{}/lease", job_prefix(cluster, job))
}

/// `vega/<cluster>/job/<job>/progress/<shard>`.
pub fn job_progress(cluster: &str, job: &str, shard: u32) -> String {
    format!("{}/progress/{}", job_prefix(cluster, job), shard_segment(shard))
}

/// `vega/<cluster>/job/<job>/progress/*` (every shard's progress).
pub fn job_progress_all(cluster: &str, job: &str) -> String {
    format!("{}/progress/*", job_prefix(cluster, job))
}

/// `vega/<cluster>/job/<job>/done/<shard>`.
pub fn job_done(cluster: &str, job: &str, shard: u32) -> String {
    format!("{}/done/{}", job_prefix(cluster, job), shard_segment(shard))
}

/// `vega/<cluster>/job/<job>/done/*`.
pub fn job_done_all(cluster: &str, job: &str) -> String {
    format!("{}/done/*", job_prefix(cluster, job))
}

/// `vega/<cluster>/job/<job>/shard/<shard>`.
pub fn job_shard(cluster: &str, job: &str, shard: u32) -> String {
    format!("{}/shard/{}", job_prefix(cluster, job), shard_segment(shard))
}

/// `vega/<cluster>/job/<job>/**` (everything of one job).
pub fn job_all(cluster: &str, job: &str) -> String {
    format!("{}/**", job_prefix(cluster, job))
}

/// `vega/<cluster>/job/*/spec` (every job's spec).
pub fn job_specs_all(cluster: &str) -> String {
    format!("{ROOT}/{cluster}/job/*/spec")
}

/// `vega/<cluster>/worker/<worker>` (a worker's liveliness token).
pub fn worker(cluster: &str, worker: &str) -> String {
    format!("{ROOT}/{cluster}/worker/{worker}")
}

/// `vega/<cluster>/worker/*` (every worker's liveliness token).
pub fn workers_all(cluster: &str) -> String {
    format!("{ROOT}/{cluster}/worker/*")
}

/// The coordinator's RPCs (Zenoh queryables).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CoordRpc {
    Submit,
    Lease,
    Renew,
    Complete,
    Status,
    Cancel,
    Pull,
}

impl CoordRpc {
    pub const ALL: [CoordRpc; 7] = [
        CoordRpc::Submit,
        CoordRpc::Lease,
        CoordRpc::Renew,
        CoordRpc::Complete,
        CoordRpc::Status,
        CoordRpc::Cancel,
        CoordRpc::Pull,
    ];

    /// The key segment: `"submit"`, `"lease"`, ...
    pub fn as_str(self) -> &'static str {
        match self {
            CoordRpc::Submit => "submit",
            CoordRpc::Lease => "lease",
            CoordRpc::Renew => "renew",
            CoordRpc::Complete => "complete",
            CoordRpc::Status => "status",
            CoordRpc::Cancel => "cancel",
            CoordRpc::Pull => "pull",
        }
    }

    /// The RPC of a key segment.
    pub fn from_segment(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// `vega/<cluster>/coord/<rpc>`.
pub fn coord(cluster: &str, rpc: CoordRpc) -> String {
    format!("{ROOT}/{cluster}/coord/{}", rpc.as_str())
}

/// `vega/<cluster>/coord/*` (every coordinator RPC; what a coordinator declares its queryable on).
pub fn coord_all(cluster: &str) -> String {
    format!("{ROOT}/{cluster}/coord/*")
}

/// `vega/<cluster>/coord/submit`.
pub fn coord_submit(cluster: &str) -> String {
    coord(cluster, CoordRpc::Submit)
}

/// `vega/<cluster>/coord/lease`.
pub fn coord_lease(cluster: &str) -> String {
    coord(cluster, CoordRpc::Lease)
}

/// `vega/<cluster>/coord/renew`.
pub fn coord_renew(cluster: &str) -> String {
    coord(cluster, CoordRpc::Renew)
}

/// `vega/<cluster>/coord/complete`.
pub fn coord_complete(cluster: &str) -> String {
    coord(cluster, CoordRpc::Complete)
}

/// `vega/<cluster>/coord/status`.
pub fn coord_status(cluster: &str) -> String {
    coord(cluster, CoordRpc::Status)
}

/// `vega/<cluster>/coord/cancel`.
pub fn coord_cancel(cluster: &str) -> String {
    coord(cluster, CoordRpc::Cancel)
}

/// `vega/<cluster>/coord/pull`.
pub fn coord_pull(cluster: &str) -> String {
    coord(cluster, CoordRpc::Pull)
}

/// The shard index of a `.../progress/<shard>`, `.../done/<shard>` or `.../shard/<shard>` key, if it is one.
pub fn parse_shard_suffix(key: &str) -> Option<u32> {
    let (head, last) = key.rsplit_once('/')?;
    let kind = head.rsplit('/').next()?;
    if !matches!(kind, "progress" | "done" | "shard") || last.is_empty() || !last.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    last.parse().ok()
}

/// The worker id of a `vega/<cluster>/worker/<worker>` key, if it is one.
pub fn parse_worker(cluster: &str, key: &str) -> Option<String> {
    let prefix = format!("{ROOT}/{cluster}/worker/");
    let id = key.strip_prefix(&prefix)?;
    (check_segment(id).is_ok()).then(|| id.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shape() {
        assert_eq!(job_spec("lab", "j1"), "vega/lab/job/j1/spec");
        assert_eq!(job_lease("lab", "j1"), "vega/lab/job/j1/lease");
        assert_eq!(job_progress("lab", "j1", 42), "vega/lab/job/j1/progress/00042");
        assert_eq!(job_done("lab", "j1", 3), "vega/lab/job/j1/done/00003");
        assert_eq!(job_shard("lab", "j1", 123456), "vega/lab/job/j1/shard/123456");
        assert_eq!(job_progress_all("lab", "j1"), "vega/lab/job/j1/progress/*");
        assert_eq!(job_all("lab", "j1"), "vega/lab/job/j1/**");
        assert_eq!(worker("lab", "w-7"), "vega/lab/worker/w-7");
        assert_eq!(workers_all("lab"), "vega/lab/worker/*");
        assert_eq!(coord_submit("lab"), "vega/lab/coord/submit");
        assert_eq!(coord_pull("lab"), "vega/lab/coord/pull");
        assert_eq!(coord_all("lab"), "vega/lab/coord/*");
        for rpc in CoordRpc::ALL {
            assert_eq!(CoordRpc::from_segment(rpc.as_str()), Some(rpc));
            assert_eq!(coord("c", rpc), format!("vega/c/coord/{}", rpc.as_str()));
        }
        assert_eq!(CoordRpc::from_segment("nope"), None);
    }

    #[test]
    fn parsing_inverts_building() {
        assert_eq!(parse_shard_suffix(&job_progress("c", "j", 17)), Some(17));
        assert_eq!(parse_shard_suffix(&job_done("c", "j", 0)), Some(0));
        assert_eq!(parse_shard_suffix(&job_shard("c", "j", 99999)), Some(99999));
        assert_eq!(parse_shard_suffix(&job_spec("c", "j")), None);
        assert_eq!(parse_shard_suffix("vega/c/job/j/done/12a"), None);
        assert_eq!(parse_shard_suffix("vega/c/job/j/done/"), None);
        assert_eq!(parse_worker("c", &worker("c", "node-1")), Some("node-1".into()));
        assert_eq!(parse_worker("c", "vega/other/worker/node-1"), None);
        assert_eq!(parse_worker("c", "vega/c/worker/a/b"), None);
    }

    #[test]
    fn segments_are_checked() {
        assert!(check_segment("lab-01_a.b").is_ok());
        for bad in ["", "a/b", "a*", "$x", "q?", "#", "a b", "t\tab"] {
            assert!(check_segment(bad).is_err(), "{bad:?}");
        }
    }
}
