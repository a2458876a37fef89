//! Zenoh session configurations: explicit endpoints, multicast scouting off.

use crate::CoordinatorError;
use std::path::Path;

/// Default Zenoh endpoint of a coordinator (and of `vega up`'s workers when none is given).
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// How a session joins the network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Run as the Zenoh router, listening on these endpoints (the coordinator by default).
    Router { listen: Vec<String> },
    /// Client of a router (workers, the CLI; a coordinator behind a stand-alone `zenohd`).
    Client { connect: Vec<String> },
}

/// Network options shared by the coordinator, the workers and the CLI.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetConfig {
    pub mode: Mode,
    /// Zenoh transport lease in milliseconds (how fast a silent peer is declared gone; Zenoh's default is
    /// 10 000). `None` keeps the default.
    pub transport_lease_ms: Option<u64>,
    /// A Zenoh JSON5 config file to start from (TLS, access control...); mode and endpoints given here are
    /// applied on top of it.
    pub config_file: Option<std::path::PathBuf>,
}

impl NetConfig {
    pub fn client(endpoint: &str) -> Self {
        NetConfig { mode: Mode::Client { connect: vec![endpoint.to_string()] }, transport_lease_ms: None, config_file: None }
    }
    pub fn router(endpoint: &str) -> Self {
        NetConfig { mode: Mode::Router { listen: vec![endpoint.to_string()] }, transport_lease_ms: None, config_file: None }
    }
}

fn json_list(v: &[String]) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "[]".into())
}

/// Builds the Zenoh config.
pub fn zenoh_config(net: &NetConfig) -> Result<zenoh::Config, CoordinatorError> {
    let mut c = match &net.config_file {
        Some(p) => load_file(p)?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v).map_err(|e| CoordinatorError::Config(format!("zenoh config `{k}` = {v}: {e}")))
    };
    match &net.mode {
        Mode::Router { listen } => {
            if listen.is_empty() {
                return Err(CoordinatorError::Config("a router needs at least one listen endpoint".into()));
            }
            set(&mut c, "mode", "\"router\"")?;
            set(&mut c, "listen/endpoints", &json_list(listen))?;
            // A router's `zenoh::open` sleeps `scouting/delay` (500 ms by default) for multicast-scouted
            // peers; with scouting off that is dead time at every coordinator start. A config file keeps
            // its own value.
            if net.config_file.is_none() {
                set(&mut c, "scouting/delay", "0")?;
            }
        }
        Mode::Client { connect } => {
            if connect.is_empty() {
                return Err(CoordinatorError::Config("a client needs at least one endpoint to connect to".into()));
            }
            set(&mut c, "mode", "\"client\"")?;
            set(&mut c, "connect/endpoints", &json_list(connect))?;
            // Reconnect quickly after the router (coordinator) restarts.
            set(&mut c, "connect/retry", r#"{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }"#)?;
        }
    }
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    if let Some(ms) = net.transport_lease_ms {
        set(&mut c, "transport/link/tx/lease", &ms.max(100).to_string())?;
    }
    Ok(c)
}

fn load_file(p: &Path) -> Result<zenoh::Config, CoordinatorError> {
    zenoh::Config::from_file(p).map_err(|e| CoordinatorError::Config(format!("zenoh config file {}: {e}", p.display())))
}

/// Opens a session.
pub async fn open(net: &NetConfig) -> Result<zenoh::Session, CoordinatorError> {
    let cfg = zenoh_config(net)?;
    zenoh::open(cfg).await.map_err(|e| CoordinatorError::Zenoh(format!("open session ({:?}): {e}", net.mode)))
}

/// Parses an environment variable holding milliseconds.
pub fn env_ms(name: &str) -> Result<Option<u64>, CoordinatorError> {
    match std::env::var(name) {
        Ok(v) => v
            .trim()
            .parse()
            .map(Some)
            .map_err(|_| CoordinatorError::Config(format!("{name}={v}: not a whole number of milliseconds"))),
        Err(_) => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_build() {
        let mut n = NetConfig::router("tcp/127.0.0.1:0");
        n.transport_lease_ms = Some(2000);
        zenoh_config(&n).unwrap();
        zenoh_config(&NetConfig::client(DEFAULT_ENDPOINT)).unwrap();
        let bad = NetConfig { mode: Mode::Client { connect: vec![] }, transport_lease_ms: None, config_file: None };
        assert!(zenoh_config(&bad).is_err());
    }

    #[test]
    fn deploy_configs_parse_and_accept_overrides() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).expect("deploy/zenoh exists") {
            let p = e.unwrap().path();
            if p.extension().and_then(|x| x.to_str()) != Some("json5") {
                continue;
            }
            zenoh::Config::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let mode = if p.to_string_lossy().contains("client") {
                Mode::Client { connect: vec![DEFAULT_ENDPOINT.into()] }
            } else {
                Mode::Router { listen: vec!["tcp/127.0.0.1:0".into()] }
            };
            zenoh_config(&NetConfig { mode, transport_lease_ms: Some(2000), config_file: Some(p.clone()) })
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
        assert!(n >= 6, "{n} configs");
    }
}
